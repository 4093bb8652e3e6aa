defaults:
  - base_svgd
