# AIRL (Fu et al., 2018) on a SAC learner: f = g(s) + gamma h(s') - h(s), SAC on f - log pi(a|s).
defaults:
  - /schema_algo_airl@_here_

name: airl
