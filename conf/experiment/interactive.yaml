# @package _global_
# BC, corrective BC, DART, DAgger, EnsembleDAgger and both gates of expert-gated DAgger on
# one budget of 10 rounds of about 1000 expert labels, everything else the library's
# defaults (the learner, the gradient steps per round, each task's collection episode
# length), 5 seeds, 2 jobs at a time with one thread each.
#
#   python scripts/train.py -m +experiment=interactive
#   python scripts/aggregate.py multirun/interactive --interactive --doc docs/interactive.md
defaults:
  - override /hydra/launcher: joblib

algo:
  rounds: 10
  labels_per_round: 1000

train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/interactive
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup,reacher_hard,pendulum_swingup
      # The longest jobs first, so that the last ones to finish are short (the tables sort their rows).
      algo: hg_dagger_ensemble,ensemble_dagger,hg_dagger,bc_corrective,bc,dart,dagger
      seed: 0,1,2,3,4
