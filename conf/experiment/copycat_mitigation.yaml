# @package _global_
# Mitigating copycat behaviour (see copycat.yaml): DAgger with the previous-action
# nuisance present, on the BC runs' label budget (5 rounds of 2000 expert labels; the
# library's default gradient steps per round), the expert or the learner driving whole
# episodes (per-step mixing would make action histories that never occur when the
# learner drives alone). Sweep the settings where the nuisance costs return, e.g.
#
#   python scripts/train.py -m +experiment=copycat_mitigation env=cartpole_balance \
#     backbone=history backbone.observation=no_velocity
#
# and action dropout with BC:
#
#   python scripts/train.py -m +experiment=copycat backbone.previous_action=true loss.action_dropout=0.5
defaults:
  - copycat
  - override /algo: dagger

algo:
  rounds: 5
  labels_per_round: 2000
  mix_mode: episode

backbone:
  previous_action: true

hydra:
  sweeper:
    params:
      backbone.previous_action: "true"
      seed: 0,1,2,3,4
