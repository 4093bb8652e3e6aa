defaults:
  - /schema_policy_svgd@_here_
  # The head's loss takes options of its own (loss.*).
  - /schema_loss_svgd@_global_.loss
