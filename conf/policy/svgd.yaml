defaults:
  - /schema_policy_svgd@_here_
