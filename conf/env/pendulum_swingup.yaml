defaults:
  - base_env

name: pendulum_swingup
