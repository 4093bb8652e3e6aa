# The head's own MLP on the current observation (the default).
defaults:
  - /schema_backbone@_here_

name: mlp
