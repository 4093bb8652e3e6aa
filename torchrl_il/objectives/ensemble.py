"""The BC loss of an ensemble: every member is cloned on the same minibatch."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from torchrl_il.policies.ensemble import EnsemblePolicy, VectorizedMembers

__all__ = ["EnsembleBCLoss"]


def _terms(out: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    return out.get("loss_bc"), out.get("action_error")


class EnsembleBCLoss(LossModule):
    """Sums the members' losses (each from :func:`~torchrl_il.objectives.make_loss`) over one minibatch.

    Members differ by their initialization only, so one gradient step of the
    ensemble is one gradient step of each member on the same data. The members'
    losses are computed in one vmapped call over the member losses' stacked
    parameters and buffers (:class:`~torchrl_il.policies.ensemble.VectorizedMembers`),
    equal to computing them one after the other, with each member's gradient
    reaching that member's own parameters; losses that draw random numbers (a
    CVAE's reparametrized latent) or that the vmap cannot hold are computed one
    after the other.

    Args:
        actor_network: the :class:`~torchrl_il.policies.EnsemblePolicy`.
        member_losses: one loss per member, in the members' order.

    Keyword Args:
        vectorize: compute the losses as one vmapped call where they allow it;
            ``False`` always computes them one after the other.

    Returns (from ``forward``):
        ``"loss_bc"`` (the sum over members) and ``"action_error"`` (their mean).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.objectives import make_loss
        >>> from torchrl_il.policies import EnsemblePolicy, make_policy
        >>> spec = Bounded(-1, 1, shape=(1,))
        >>> ensemble = EnsemblePolicy([make_policy("gaussian", Unbounded(shape=(3,)), spec) for _ in range(3)],
        ...                           action_spec=spec)
        >>> loss = make_loss(ensemble)
        >>> data = TensorDict({"observation": torch.randn(8, 3), "expert_action": torch.rand(8, 1) * 2 - 1}, [8])
        >>> loss(data)["loss_bc"].shape, loss.vectorized
        (torch.Size([]), True)
    """

    out_keys = ["loss_bc", "action_error"]

    def __init__(self, actor_network: EnsemblePolicy, member_losses: Sequence[LossModule], *,
                 vectorize: bool = True) -> None:
        super().__init__()
        if len(member_losses) != len(actor_network.members):
            raise ValueError(f"{len(actor_network.members)} members need as many losses, got {len(member_losses)}")
        self.actor_network = actor_network
        self.member_losses = nn.ModuleList(member_losses)
        self.vectorize = vectorize
        self._together = VectorizedMembers(list(member_losses))
        if not vectorize:
            self._together.reason = "vectorize=False"

    @property
    def vectorized(self) -> bool:
        """Whether the members' losses are computed as one vmapped call."""
        return self._together.vectorized

    @property
    def in_keys(self):
        return list(dict.fromkeys(k for loss in self.member_losses for k in loss.in_keys))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def check_vectorized(self, tensordict: TensorDictBase) -> bool:
        """Finds on ``tensordict`` (a few training transitions) whether the losses run as one vmapped call.

        An eager call without gradients and without the one-by-one fallback, so no random
        number is drawn; a compiled training step built afterwards takes the path found
        here rather than finding out while it compiles (a loss that cannot be vmapped
        would make the whole compiled step fall back).

        Returns:
            :attr:`vectorized`.
        """
        if self.vectorized and not torch.compiler.is_compiling():
            with torch.no_grad():
                self._together(tensordict, _terms)
        return self.vectorized

    def member_terms(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Every member's ``"loss_bc"`` and ``"action_error"``, ``[num_members]`` each."""
        together = self._together(tensordict, _terms)
        if together is not None:
            return together
        outs = [loss(tensordict) for loss in self.member_losses]
        return torch.stack([o["loss_bc"] for o in outs]), torch.stack([o["action_error"] for o in outs])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        losses, errors = self.member_terms(tensordict)
        return TensorDict({"loss_bc": losses.sum(), "action_error": errors.mean()})
