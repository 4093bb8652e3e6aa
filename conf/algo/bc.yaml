defaults:
  - base_algo

name: bc
