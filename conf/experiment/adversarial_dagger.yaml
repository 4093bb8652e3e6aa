# @package _global_
# The DAgger baseline of +experiment=adversarial: 40 rounds of about 1000 expert labels (the
# 40k environment steps of a GAIL run as labels), everything else the library's defaults.
defaults:
  - override /algo: dagger
  - override /hydra/launcher: joblib

algo:
  rounds: 40
  labels_per_round: 1000

train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/adversarial_dagger
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup,reacher_hard
      seed: 0,1,2,3,4
