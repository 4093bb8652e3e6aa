defaults:
  - /schema_policy_mog@_here_
