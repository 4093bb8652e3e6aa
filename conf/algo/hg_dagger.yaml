# HG-DAgger (Kelly et al., 2019): the learner drives, the expert takes over when it judges the learner wrong.
defaults:
  - base_hg_dagger

name: hg_dagger
gate: expert
