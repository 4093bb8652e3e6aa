# @package _global_
# The default experiment (`make demo`): BC and DAgger on cartpole_swingup with the library's
# defaults, on one budget: 10 rounds of about 1000 expert labels each, the same gradient
# steps per round. BC's rounds are expert demonstrations; DAgger's after the first are the
# learner's own states, labelled by the expert. One seed, both runs at once.
#
#   python scripts/train.py -m +experiment=demo
#   python scripts/demo.py                        # the same, then the table and the figure
defaults:
  - override /hydra/launcher: joblib

algo:
  rounds: 10
train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/demo
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup
      algo: bc,dagger
      seed: "0"
