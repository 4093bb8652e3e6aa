defaults:
  - /schema_policy_deterministic@_here_
