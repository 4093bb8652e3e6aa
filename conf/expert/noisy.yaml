# The scripted expert with Gaussian label noise of std expert.noise_std (of half the range).
defaults:
  - /schema_expert@_here_

kind: noisy
