# TorchRL's LSTMModule in front of the head, trained on slices of `sequence_length` steps.
defaults:
  - /schema_backbone@_here_

name: lstm
hidden_size: 128
sequence_length: 32
