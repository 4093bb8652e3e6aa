# @package _global_
# Action chunks under non-Markovian experts: BC from 10 demonstrations with the default
# Gaussian head predicting the next k = 1, 4, 8, 16 actions (executed receding-horizon,
# the whole chunk before planning again), under the delayed and the smoothed expert of
# the history study (nonmarkov.yaml), on point_mass_easy and cartpole_swingup, 5 seeds.
# Does planning k steps ahead stand in for the history the experts act on?
#
#   python scripts/train.py -m +experiment=chunking
#   python scripts/nonmarkov.py chunks multirun/chunking --history multirun/nonmarkov --doc docs/results.md --png docs/chunking.png
defaults:
  - nonmarkov
  - override /backbone: mlp

hydra:
  sweep:
    dir: multirun/chunking/${env.name}
    subdir: ${expert.kind}_chunk${policy.chunk}_s${seed}
  sweeper:
    params:
      env: point_mass_easy,cartpole_swingup
      expert: delayed,smoothed
      policy.chunk: 1,4,8,16
      backbone.length: 1  # (not read by the mlp backbone)
      seed: 0,1,2,3,4
