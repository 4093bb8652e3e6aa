defaults:
  - /schema_logger@_here_

kind: csv
