# DAgger (Ross et al., 2011): expert demonstrations in round 0, then the learner drives and the expert labels.
defaults:
  - base_dagger

name: dagger
