# GAIL with an off-policy learner (Discriminator-Actor-Critic): SAC on the discriminator's log-odds.
defaults:
  - /schema_algo_gail@_here_

name: gail
