defaults:
  - base_expert

kind: scripted
