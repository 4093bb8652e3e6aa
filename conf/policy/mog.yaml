# @package _global_
# The mixture-of-Gaussians head, and its learning rate: at the library's 1e-3 the mixture's
# weights collapse onto one broad component on some seeds of point_mass_obstacle and the
# committed mode runs into the obstacle; 3e-4 fits both modes (docs/defaults.md, "A head's
# settings"). Override it like any option (train.lr=...).
defaults:
  - /schema_policy_mog@policy
  - _self_

train:
  lr: 3e-4
