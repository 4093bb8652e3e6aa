# DAgger (Ross et al., 2011): expert demonstrations in round 0, then the learner drives and the expert labels.
defaults:
  - /schema_algo_dagger@_here_
  - beta_schedule: first_round
  - _self_

name: dagger
