# beta0 in round 0, falling linearly to 0 at rounds_to_zero.
defaults:
  - /schema_beta_schedule_linear@_here_
