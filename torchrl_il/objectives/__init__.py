"""Losses: one TorchRL ``LossModule`` per policy family."""

from torchrl_il.objectives.bc import BehaviorCloningLoss, shrink_into_bounds
from torchrl_il.objectives.ensemble import EnsembleBCLoss

__all__ = ["BehaviorCloningLoss", "EnsembleBCLoss", "shrink_into_bounds"]
