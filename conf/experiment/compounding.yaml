# @package _global_
# BC and DAgger in rounds on the interactive budget, every round's policy kept, for the
# compounding-error analysis (scripts/compounding_error.py dmcontrol multirun/compounding).
#
#   python scripts/train.py -m +experiment=compounding
defaults:
  - interactive
  - _self_

hydra:
  sweep:
    dir: multirun/compounding
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup,reacher_hard,pendulum_swingup
      algo: bc,dagger
      seed: 0,1,2,3,4
