# beta = p ** i in round i.
defaults:
  - /schema_beta_schedule_exponential@_here_
