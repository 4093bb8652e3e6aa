# @package _global_
# Behavioral cloning against the number of demonstrations: 1, 5, 10 and 25 expert episodes
# of each of the six foundation tasks, 5 seeds, the library's defaults otherwise (the
# learner and its gradient steps: docs/defaults.md). 2 jobs at a time, one thread each.
#
#   python scripts/train.py -m +experiment=bc_demos
#   python scripts/aggregate.py multirun/bc_demos --doc docs/results.md --section bc-demos
defaults:
  - override /hydra/launcher: joblib


train:
  progress: false
  threads: 1

eval:
  sample: false

hydra:
  sweep:
    dir: multirun/bc_demos
    subdir: ${env.name}_d${data.num_demos}_s${seed}
  sweeper:
    params:
      env: cartpole_balance,cartpole_swingup,pendulum_swingup,point_mass_easy,reacher_easy,reacher_hard
      data.num_demos: 1,5,10,25
      seed: 0,1,2,3,4
