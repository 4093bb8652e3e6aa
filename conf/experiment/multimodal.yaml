# @package _global_
# Every policy head cloned from the same 20 demonstrations of the bimodal obstacle task
# (5000 expert labels, 3000 gradient steps), 5 seeds, the default 30 evaluation episodes
# each, acting by the head's deterministic rule and by sampling (eval.sample, on by
# default); 2 jobs at a time, one thread each.
#
#   python scripts/train.py -m +experiment=multimodal
#   python scripts/multimodal.py obstacle multirun/multimodal --doc docs/results.md
defaults:
  - override /env: point_mass_obstacle
  - override /hydra/launcher: joblib

data:
  num_demos: 20

train:
  progress: false
  threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/multimodal
    subdir: ${policy.name}_s${seed}
  sweeper:
    params:
      policy: gaussian,mog,cvae,realnvp,svgd,autoregressive
      seed: 0,1,2,3,4
