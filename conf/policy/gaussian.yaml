defaults:
  - /schema_policy_gaussian@_here_
