defaults:
  - /schema_policy_realnvp@_here_
