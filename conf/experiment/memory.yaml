# @package _global_
# The memory task: the goal cue is shown only while the task holds the mass still,
# so a policy must remember it. BC from 20 demonstrations with each backbone, 5 seeds;
# the recurrent ones train on whole episodes (slices from the episode start).
#
#   python scripts/train.py -m +experiment=memory
#   python scripts/nonmarkov.py memory multirun/memory --doc docs/results.md
defaults:
  - override /env: point_mass_cue
  - override /hydra/launcher: joblib

data:
  num_demos: 20

backbone:
  length: 4
  sequence_length: 200
  slice_from: episode_start

train:
  steps: 1500
  batch_size: 1600
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/memory
    subdir: ${backbone.name}_s${seed}
  sweeper:
    params:
      backbone: mlp,history,lstm,gru
      seed: 0,1,2,3,4
