defaults:
  - /schema_policy_autoregressive@_here_
  # The head's loss takes options of its own (loss.*).
  - /schema_loss_autoregressive@_global_.loss
