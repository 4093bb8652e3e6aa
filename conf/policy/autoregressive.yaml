defaults:
  - /schema_policy_autoregressive@_here_
