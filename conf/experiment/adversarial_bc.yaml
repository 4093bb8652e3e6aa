# @package _global_
# The BC baseline of +experiment=adversarial: the Gaussian policy from the same 10 demonstrations.
defaults:
  - override /algo: bc
  - override /hydra/launcher: joblib

data:
  num_demos: 10

train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/adversarial_bc
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup,reacher_hard
      seed: 0,1,2,3,4
