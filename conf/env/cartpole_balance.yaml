defaults:
  - base_env

name: cartpole_balance
