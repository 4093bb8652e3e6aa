# @package _global_
# Non-Markovian experts: the delayed expert (acts on the observation of 4 steps ago)
# and the smoothed one (a moving average of its actions) on point_mass_easy and
# cartpole_swingup. BC from
# 10 demonstrations with history windows of k = 1..32 and with recurrent backbones,
# 5 seeds: does seeing the past lower the validation loss and raise the return?
#
#   python scripts/train.py -m +experiment=nonmarkov
#   python scripts/train.py -m +experiment=nonmarkov_recurrent
#   python scripts/nonmarkov.py history multirun/nonmarkov --doc docs/results.md --png docs/history.png
defaults:
  - override /env: point_mass_easy
  - override /backbone: history
  - override /hydra/launcher: joblib

data:
  num_demos: 10

train:
  progress: false
  threads: 1

eval:
  sample: false

hydra:
  sweep:
    dir: multirun/nonmarkov/history/${env.name}
    subdir: ${expert.kind}_${backbone.name}${backbone.length}_s${seed}
  sweeper:
    params:
      env: point_mass_easy,cartpole_swingup
      expert: delayed,smoothed
      backbone.length: 1,2,4,8,16,32
      seed: 0,1,2,3,4
