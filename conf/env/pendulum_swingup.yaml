defaults:
  - /schema_env@_here_

name: pendulum_swingup
