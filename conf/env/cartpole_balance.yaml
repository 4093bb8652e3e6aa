defaults:
  - /schema_env@_here_

name: cartpole_balance
