defaults:
  - /schema_policy_cvae@_here_
