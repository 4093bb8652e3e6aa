defaults:
  - /schema_env@_here_

name: reacher_easy
