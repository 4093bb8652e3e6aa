# GAIL with an off-policy learner (Discriminator-Actor-Critic): SAC on the discriminator's log-odds.
defaults:
  - base_gail

name: gail
