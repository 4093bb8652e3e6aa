defaults:
  - /schema_policy_cvae@_here_
  # The head's loss takes options of its own (loss.*).
  - /schema_loss_cvae@_global_.loss
