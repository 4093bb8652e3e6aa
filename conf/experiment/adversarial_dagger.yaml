# @package _global_
# The DAgger baseline of +experiment=adversarial: round 0 is 10 expert demonstrations (as BC's),
# then 3 rounds of 10 learner episodes labelled by the expert; the Gaussian policy, 1000 gradient
# steps per round from the previous round's weights.
defaults:
  - override /algo: dagger
  - override /hydra/launcher: joblib

algo:
  rounds: 4
  labels_per_round: 10000
  episode_steps: 1000
  steps_per_round: 1000

train:
  progress: false
  threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/adversarial_dagger
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup,reacher_hard
      seed: 0,1,2
