# The task's own expert (env.expert): its scripted controller, or on the locomotion tasks
# the learned one shipped in the package. expert=scripted or expert=learned name one.
defaults:
  - /schema_expert@_here_
