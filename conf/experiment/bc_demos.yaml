# @package _global_
# Behavioral cloning against the number of demonstrations: the Gaussian head on 1, 5,
# 10 and 25 expert episodes of each of the six foundation tasks, 3 seeds, 3000 gradient
# steps. Its scale is bounded below by 0.3 (in the tanh's pre-image): with the default
# 1e-4 the likelihood concentrates on the many near-stationary labels of a
# demonstration, and the policy copies them more precisely than the rare moving ones.
# The hidden activation is GELU: on 25 reacher demonstrations (3 seeds) it gave 0.88
# (reacher_easy) and 0.76 (reacher_hard) against ReLU's 0.84 and 0.64, ELU's 0.65 and
# 0.50 and tanh's 0.77 and 0.58. Reacher's joint angles are seen as cos and sin (the
# task's default; no other task has raw angles). 2 jobs at a time, one thread each.
#
#   python scripts/train.py -m +experiment=bc_demos
#   python scripts/aggregate.py multirun/bc_demos --doc docs/results.md --section bc-demos
defaults:
  - override /hydra/launcher: joblib

policy:
  scale_lb: 0.3
  activation: gelu

train:
  progress: false
  threads: 1

eval:
  sample: false

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/bc_demos
    subdir: ${env.name}_d${data.num_demos}_s${seed}
  sweeper:
    params:
      env: cartpole_balance,cartpole_swingup,pendulum_swingup,point_mass_easy,reacher_easy,reacher_hard
      data.num_demos: 1,5,10,25
      seed: 0,1,2
