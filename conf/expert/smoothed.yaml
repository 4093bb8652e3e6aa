# The scripted expert, smoothed by a moving average with weight expert.smoothing.
defaults:
  - /schema_expert@_here_

kind: smoothed
