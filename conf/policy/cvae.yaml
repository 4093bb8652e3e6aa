defaults:
  - base_cvae
