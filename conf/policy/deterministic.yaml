defaults:
  - base_deterministic
