defaults:
  - base_env

name: cheetah_run
