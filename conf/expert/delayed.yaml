# The scripted expert, acting expert.delay steps late.
defaults:
  - base_expert

kind: delayed
