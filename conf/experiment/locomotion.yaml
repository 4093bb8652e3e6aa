# @package _global_
# BC and DAgger on the locomotion tasks, imitating the shipped SAC experts: a deterministic
# 2x256 MLP, 10 rounds of 2000 expert labels (full episodes: cheetah 250 agent steps, walker 500),
# 500 gradient steps per round from the previous round's weights, 3 seeds, 2 jobs at a time.
#
#   OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=locomotion
#   python scripts/aggregate.py multirun/locomotion --interactive --doc docs/results.md
defaults:
  - override /expert: learned
  - override /policy: deterministic
  - override /hydra/launcher: joblib

algo:
  rounds: 10
  labels_per_round: 2000
  episode_steps: 500
  steps_per_round: 500
  warm_start: true

train:
  progress: false
  threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/locomotion
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cheetah_run,walker_walk
      algo: bc,dagger
      seed: 0,1,2
