defaults:
  - base_logger

kind: none
