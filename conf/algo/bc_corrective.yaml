# BC with corrective labels: the expert labels perturbed physics states near its demonstrations.
defaults:
  - /schema_algo_corrective@_here_

name: bc_corrective
