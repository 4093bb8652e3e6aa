"""Loss modules: what each policy family is trained to minimize."""

from torchrl_il.objectives.bc import BehaviorCloningLoss, shrink_into_bounds
from torchrl_il.objectives.ensemble import EnsembleBCLoss
from torchrl_il.objectives.heads import HEAD_LOSSES, HeadLoss, MaximumLikelihoodLoss, make_loss

__all__ = [
    "HEAD_LOSSES",
    "BehaviorCloningLoss",
    "EnsembleBCLoss",
    "HeadLoss",
    "MaximumLikelihoodLoss",
    "make_loss",
    "shrink_into_bounds",
]
