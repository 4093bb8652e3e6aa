# @package _global_
# BC and DAgger on the locomotion tasks, imitating their own experts (the shipped SAC actors):
# 20 rounds of about 1000 expert labels, everything else the library's defaults, 5 seeds,
# 2 jobs at a time.
#
#   OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=locomotion
#   python scripts/aggregate.py multirun/locomotion --interactive --doc docs/results.md
defaults:
  - override /hydra/launcher: joblib

algo:
  rounds: 20
  labels_per_round: 1000

train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/locomotion
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cheetah_run,walker_walk
      algo: bc,dagger
      seed: 0,1,2,3,4
