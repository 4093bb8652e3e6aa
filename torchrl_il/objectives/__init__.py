"""Losses: one TorchRL ``LossModule`` per policy family."""

from torchrl_il.objectives.bc import BehaviorCloningLoss, shrink_into_bounds

__all__ = ["BehaviorCloningLoss", "shrink_into_bounds"]
