# @package _global_
# GAIL as in +experiment=adversarial, its actor first trained by BC on the same demonstrations
# (3000 steps, as the BC baseline), on cartpole swing-up.
defaults:
  - adversarial
  - _self_

algo:
  bc_steps: 3000

hydra:
  sweep:
    dir: multirun/adversarial_bcinit
  sweeper:
    params:
      env: cartpole_swingup
      seed: 0,1,2
