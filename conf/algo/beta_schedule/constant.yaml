# The same beta every round.
defaults:
  - /schema_beta_schedule_constant@_here_
