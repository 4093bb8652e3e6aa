# @package _global_
# Causal confusion: BC with and without the previous executed action among the
# learner's inputs (a nuisance that correlates with the expert's next action), with
# full observations and with the velocities hidden, with and without a history
# window; 10 demonstrations, 5 seeds, on cartpole_balance and point_mass_easy.
# Mitigations (DAgger mixing per episode, and action dropout) are run where the
# nuisance costs return; see docs/results.md for the commands.
#
#   python scripts/train.py -m +experiment=copycat
#   python scripts/nonmarkov.py copycat multirun/copycat --doc docs/results.md --png docs/copycat.png
defaults:
  - override /hydra/launcher: joblib

data:
  num_demos: 10

backbone:
  length: 2

train:
  progress: false
  threads: 1

eval:
  sample: false

hydra:
  sweep:
    dir: multirun/copycat/${env.name}
    subdir: ${algo.name}_${backbone.name}_${backbone.observation}_prev${backbone.previous_action}_drop${loss.action_dropout}_s${seed}
  sweeper:
    params:
      env: cartpole_balance,point_mass_easy
      backbone: mlp,history
      backbone.observation: full,no_velocity
      backbone.previous_action: false,true
      seed: 0,1,2,3,4
