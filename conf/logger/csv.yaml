defaults:
  - base_logger

kind: csv
