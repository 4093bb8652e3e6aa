defaults:
  - /schema_policy_act@_here_
  # The head's loss takes options of its own (loss.*).
  - /schema_loss_act@_global_.loss
