# The scripted expert, acting expert.delay steps late.
defaults:
  - /schema_expert@_here_

kind: delayed
