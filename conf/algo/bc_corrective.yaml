# BC with corrective labels: the expert labels perturbed physics states near its demonstrations.
defaults:
  - base_corrective

name: bc_corrective
