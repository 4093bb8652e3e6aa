defaults:
  - /schema_env@_here_

name: cheetah_run
