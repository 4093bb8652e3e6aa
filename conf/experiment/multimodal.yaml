# @package _global_
# Every policy head cloned from the same demonstrations of the bimodal obstacle task, at
# the default 10 and at 20 (2500 and 5000 expert labels, 3000 gradient steps), on seeds
# 0-9 (the claims are checked on seeds 0-4 and 5-9 apart), the default 30 evaluation
# episodes each, acting by the head's deterministic rule and by sampling (eval.sample,
# on by default); 2 jobs at a time, one thread each.
#
#   python scripts/train.py -m +experiment=multimodal
#   python scripts/multimodal.py obstacle multirun/multimodal --doc docs/results.md
defaults:
  - override /env: point_mass_obstacle
  - override /hydra/launcher: joblib

train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/multimodal
    subdir: ${policy.name}_d${data.num_demos}_s${seed}
  sweeper:
    params:
      # The slowest heads first, so that the last jobs to finish are short.
      policy: realnvp,svgd,cvae,autoregressive,mog,gaussian
      data.num_demos: 20,10
      seed: 0,1,2,3,4,5,6,7,8,9
