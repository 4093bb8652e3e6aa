defaults:
  - base_autoregressive
