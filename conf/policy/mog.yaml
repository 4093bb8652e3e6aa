defaults:
  - base_mog
