defaults:
  - /schema_policy_diffusion@_here_
