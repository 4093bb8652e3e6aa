# @package _global_
# BC, corrective BC, DART, DAgger and both gates of expert-gated DAgger on one budget:
# the same network (a deterministic 2x256 MLP), 10 rounds of about 1000 expert labels (episodes cut to 250 steps),
# 300 gradient steps per round from the previous round's weights, 5 seeds, 2 jobs at
# a time with one thread each.
#
#   python scripts/train.py -m +experiment=interactive
#   python scripts/aggregate.py multirun/interactive --interactive --doc docs/interactive.md
defaults:
  - override /policy: deterministic
  - override /hydra/launcher: joblib

algo:
  rounds: 10
  labels_per_round: 1000
  episode_steps: 250
  steps_per_round: 300
  warm_start: true

train:
  progress: false
  threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/interactive
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup,reacher_hard,pendulum_swingup
      # The longest jobs first, so that the last ones to finish are short (the tables sort their rows).
      algo: hg_dagger_ensemble,hg_dagger,bc_corrective,bc,dart,dagger
      seed: 0,1,2,3,4
