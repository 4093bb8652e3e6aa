defaults:
  - base_env

name: cartpole_swingup
