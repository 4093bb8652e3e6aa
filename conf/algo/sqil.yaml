# SQIL (Reddy et al., 2020) on a SAC learner: demonstrations with reward 1, the learner's own steps with 0.
defaults:
  - /schema_algo_sqil@_here_

name: sqil
