# DART (Laskey et al., 2017): the expert drives with noise fitted to the learner's error; clean labels.
defaults:
  - /schema_algo_dart@_here_

name: dart
