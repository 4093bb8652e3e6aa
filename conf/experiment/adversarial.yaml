# @package _global_
# GAIL with a SAC learner from 10 demonstrations on cartpole swing-up and reacher hard, 3 seeds,
# 2 jobs at a time with one thread each. Baselines: +experiment=adversarial_bc, adversarial_dagger.
#
#   OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial
#   python scripts/adversarial.py multirun/adversarial multirun/adversarial_bc multirun/adversarial_dagger multirun/adversarial_bcinit --doc docs/results.md --png docs/adversarial.png
defaults:
  - override /algo: gail
  - override /hydra/launcher: joblib

data:
  num_demos: 10

algo:
  env_steps: 40000
  eval_every: 5000
  checkpoint_every: 20000

train:
  progress: false
  threads: 1

hydra:
  sweep:
    dir: multirun/adversarial
    subdir: ${env.name}_${algo.name}_s${seed}
  sweeper:
    params:
      env: cartpole_swingup,reacher_hard
      seed: 0,1,2
