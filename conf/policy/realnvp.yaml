defaults:
  - base_realnvp
