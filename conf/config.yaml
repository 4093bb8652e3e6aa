# The default experiment: behavioral cloning of the scripted expert on cartpole swing-up.
defaults:
  - base_config
  - env: cartpole_swingup
  - expert: task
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
  callbacks:
    # A run folder that cannot be created is refused in one line, before Hydra creates it.
    run_dir_check:
      _target_: torchrl_il.runs.RunDirCheck
    # When a multirun ends: how many jobs finished, were skipped, resumed, failed or are missing.
    sweep_summary:
      _target_: torchrl_il.sweeps.SweepSummary
