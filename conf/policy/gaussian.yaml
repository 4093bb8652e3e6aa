defaults:
  - base_gaussian
