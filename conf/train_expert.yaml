# Train a SAC expert and export it: python scripts/train_expert.py env=cheetah_run
# Resume an interrupted run: python scripts/train_expert.py env=cheetah_run run_dir=<its dir> resume=true
defaults:
  - base_train_expert
  - env: cheetah_run
  - logger: wandb
  - _self_

run_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/experts/${now:%Y-%m-%d}/${now:%H-%M-%S}_${env.name}_s${seed}
  job:
    chdir: false
