# The head's own MLP on the current observation (the default).
defaults:
  - base_backbone

name: mlp
