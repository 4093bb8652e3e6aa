# @package _global_
# The recurrent half of the non-Markovian expert study (see nonmarkov.yaml): LSTM and
# GRU backbones on slices of 32 steps, the same demonstrations, budget and seeds.
#
#   python scripts/train.py -m +experiment=nonmarkov_recurrent
defaults:
  - nonmarkov
  - override /backbone: lstm

hydra:
  sweep:
    dir: multirun/nonmarkov/recurrent/${env.name}
    subdir: ${expert.kind}_${backbone.name}_s${seed}
  sweeper:
    params:
      env: point_mass_easy,cartpole_swingup
      expert: delayed,smoothed
      backbone: lstm,gru
      backbone.length: 1  # (not read by recurrent backbones)
      seed: 0,1,2,3,4
