# @package _global_
# The diffusion head, and its gradient steps in BC: at the library's 3000 its deterministic
# rule stays under the obstacle study's 90% success on point_mass_obstacle, at 6000 it clears
# it (run seeds 100-104: docs/defaults.md, "A head's settings"). Override it like any option
# (train.steps=...).
defaults:
  - /schema_policy_diffusion@policy
  - _self_

train:
  steps: 6000
