defaults:
  - base_env

name: walker_walk
