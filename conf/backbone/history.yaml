# A window of the last `length` observations (zero-padded at episode starts) in front of the head.
defaults:
  - /schema_backbone@_here_

name: history
length: 4
