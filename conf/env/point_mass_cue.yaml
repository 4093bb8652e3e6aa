defaults:
  - /schema_env@_here_

name: point_mass_cue
