defaults:
  - base_env

name: point_mass_cue
