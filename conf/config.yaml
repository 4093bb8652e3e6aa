# The default experiment: behavioral cloning of the scripted expert on cartpole swing-up.
defaults:
  - base_config
  - env: cartpole_swingup
  - expert: scripted
  - policy: gaussian
  - backbone: mlp
  - algo: bc
  - logger: wandb
  - _self_

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${env.name}_${algo.name}_${policy.name}_s${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
