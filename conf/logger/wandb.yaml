defaults:
  - base_logger

kind: wandb
