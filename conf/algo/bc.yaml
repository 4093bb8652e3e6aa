defaults:
  - /schema_algo@_here_

name: bc
