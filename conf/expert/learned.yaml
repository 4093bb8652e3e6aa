defaults:
  - /schema_expert@_here_

# A SAC actor trained by scripts/train_expert.py: the one shipped for the task, or path=<file.pt>.
kind: learned
