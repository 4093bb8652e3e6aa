# The scripted expert with Gaussian label noise of std expert.noise_std (of half the range).
defaults:
  - base_expert

kind: noisy
