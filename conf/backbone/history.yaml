# A window of the last `length` observations (zero-padded at episode starts) in front of the head.
defaults:
  - base_backbone

name: history
length: 4
