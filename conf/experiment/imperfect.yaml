# @package _global_
# BC, DAgger and expert-gated DAgger under each imperfect expert on cartpole swing-up,
# on the budget of the interactive experiment, 5 seeds (the scripted expert's runs are
# those of the interactive experiment).
#
#   python scripts/train.py -m +experiment=imperfect
#   python scripts/aggregate.py multirun/imperfect --imperfect --doc docs/results.md
defaults:
  - interactive
  - _self_

hydra:
  sweep:
    dir: multirun/imperfect
    subdir: ${env.name}_${expert.kind}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup
      expert: delayed,noisy,smoothed
      algo: bc,dagger,hg_dagger
      seed: 0,1,2,3,4
