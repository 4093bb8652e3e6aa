# HG-DAgger (Kelly et al., 2019): the learner drives, the expert takes over when it judges the learner wrong.
defaults:
  - /schema_algo_hg_dagger@_here_

name: hg_dagger
gate: expert
