defaults:
  - base_env

name: reacher_easy
