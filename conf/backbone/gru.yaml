# TorchRL's GRUModule in front of the head, trained on slices of `sequence_length` steps.
defaults:
  - base_backbone

name: gru
hidden_size: 128
sequence_length: 32
