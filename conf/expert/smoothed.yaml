# The scripted expert, smoothed by a moving average with weight expert.smoothing.
defaults:
  - base_expert

kind: smoothed
