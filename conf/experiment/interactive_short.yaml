# @package _global_
# The interactive comparison on reacher_hard with episodes cut to 50 steps: the reacher's
# expert reaches its target within about 30 steps, so shorter episodes spend the same
# label budget on many more targets and arm configurations (20 per round instead of 4).
#
#   python scripts/train.py -m +experiment=interactive_short
#   python scripts/aggregate.py multirun/interactive_short --interactive --doc docs/results.md \
#     --section interactive-short --png docs/interactive_short.png
defaults:
  - interactive
  - _self_

algo:
  episode_steps: 50

hydra:
  sweep:
    dir: multirun/interactive_short
  sweeper:
    params:
      env: reacher_hard
      # The longest jobs first, so that the last ones to finish are short (the tables sort their rows).
      algo: hg_dagger_ensemble,hg_dagger,bc_corrective,bc,dart,dagger
      seed: 0,1,2,3,4
