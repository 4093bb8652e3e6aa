defaults:
  - /schema_env@_here_

name: walker_walk
