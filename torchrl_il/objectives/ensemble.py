"""The BC loss of an ensemble: every member is cloned on the same minibatch."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from torchrl_il.policies.ensemble import EnsemblePolicy

__all__ = ["EnsembleBCLoss"]


class EnsembleBCLoss(LossModule):
    """Sums the members' losses (each from :func:`~torchrl_il.objectives.make_loss`) over one minibatch.

    Members differ by their initialization only, so one gradient step of the
    ensemble is one gradient step of each member on the same data.

    Args:
        actor_network: the :class:`~torchrl_il.policies.EnsemblePolicy`.
        member_losses: one loss per member, in the members' order.

    Returns (from ``forward``):
        ``"loss_bc"`` (the sum over members) and ``"action_error"`` (their mean).
    """

    out_keys = ["loss_bc", "action_error"]

    def __init__(self, actor_network: EnsemblePolicy, member_losses: Sequence[LossModule]) -> None:
        super().__init__()
        if len(member_losses) != len(actor_network.members):
            raise ValueError(f"{len(actor_network.members)} members need as many losses, got {len(member_losses)}")
        self.actor_network = actor_network
        self.member_losses = nn.ModuleList(member_losses)

    @property
    def in_keys(self):
        return list(dict.fromkeys(k for loss in self.member_losses for k in loss.in_keys))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        outs = [loss(tensordict) for loss in self.member_losses]
        return TensorDict(
            {
                "loss_bc": torch.stack([o["loss_bc"] for o in outs]).sum(),
                "action_error": torch.stack([o["action_error"] for o in outs]).mean(),
            }
        )
