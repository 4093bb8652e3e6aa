defaults:
  - /schema_expert@_here_

kind: scripted
