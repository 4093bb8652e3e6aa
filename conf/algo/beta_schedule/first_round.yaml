# The expert alone in round 0 (plain demonstrations), the learner alone after.
defaults:
  - /schema_beta_schedule@_here_
