"""Behavioral cloning losses: maximum likelihood or regression on the expert's labels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_il import keys

__all__ = ["BehaviorCloningLoss", "shrink_into_bounds"]


def shrink_into_bounds(
    action: torch.Tensor, low: torch.Tensor, high: torch.Tensor, margin: float
) -> torch.Tensor:
    """Moves actions at least ``margin`` (a fraction of the half-range) inside the bounds.

    A tanh-squashed likelihood is infinite at the bounds themselves, and a bang-bang
    expert's labels sit exactly there; shrinking them keeps the loss finite and
    dominated by the rest of the data.
    """
    inset = margin * (high - low) / 2
    return torch.minimum(torch.maximum(action, low + inset), high - inset)


class BehaviorCloningLoss(LossModule):
    """Behavioral cloning (Pomerleau 1991): supervised learning of the expert's action.

    With a probabilistic actor (a ``ProbabilisticActor``) the loss is the negative
    log-likelihood of the expert's label; with a deterministic actor it is the mean
    squared error. TorchRL's ``BCLoss`` reads the prediction from the entry that
    holds the target, so it cannot keep the label ``"expert_action"`` apart from the
    executed ``"action"`` that DAgger also stores; this loss reads the target from its
    own key and keeps the actor's outputs where the actor writes them.

    Args:
        actor_network: the policy being trained.

    Keyword Args:
        label_margin: labels are moved this fraction of the half-range inside the
            bounds before scoring (see :func:`shrink_into_bounds`); 0 disables it.
        reduction: ``"mean"``, ``"sum"`` or ``"none"``.

    Returns (from ``forward``):
        ``"loss_bc"`` (differentiable) and the detached diagnostic ``"action_error"``
        (mean absolute error of the actor's deterministic action, or of its prediction).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies import make_gaussian_policy
        >>> actor = make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)))
        >>> loss = BehaviorCloningLoss(actor)
        >>> data = TensorDict({"observation": torch.randn(8, 3),
        ...                    "expert_action": torch.rand(8, 2) * 2 - 1}, [8])
        >>> loss(data)["loss_bc"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read by the loss.

        Attributes:
            expert_action: the label. Defaults to ``"expert_action"``.
            action: where the actor writes its action. Defaults to ``"action"``.
        """

        expert_action: NestedKey = keys.EXPERT_ACTION
        action: NestedKey = keys.ACTION

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_bc", "action_error"]

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        label_margin: float = 1e-3,
        reduction: Literal["mean", "sum", "none"] = "mean",
    ) -> None:
        super().__init__()
        self.actor_network = actor_network
        self.probabilistic = isinstance(actor_network, ProbabilisticTensorDictSequential)
        self.label_margin = label_margin
        self.reduction = reduction
        spec = actor_network.spec if self.probabilistic else None
        if spec is not None and self.label_margin > 0:
            action_spec = spec[self.tensor_keys.action] if hasattr(spec, "keys") else spec
            self.register_buffer("low", action_spec.space.low.clone().float(), persistent=False)
            self.register_buffer("high", action_spec.space.high.clone().float(), persistent=False)
        else:
            self.low = self.high = None

    @property
    def in_keys(self):
        return [self.tensor_keys.expert_action, *self.actor_network.in_keys]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _reduce(self, loss: torch.Tensor) -> torch.Tensor:
        if self.reduction == "mean":
            return loss.mean()
        if self.reduction == "sum":
            return loss.sum()
        return loss

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        target = tensordict.get(self.tensor_keys.expert_action)
        if self.probabilistic:
            dist = self.actor_network.get_dist(tensordict.copy())
            if self.low is not None:
                target = shrink_into_bounds(target, self.low, self.high, self.label_margin)
            loss = -dist.log_prob(target)
            with torch.no_grad():
                error = (dist.deterministic_sample - target).abs().mean()
        else:
            prediction = self.actor_network(tensordict.copy()).get(self.tensor_keys.action)
            loss = (prediction - target).pow(2).sum(-1)
            error = (prediction.detach() - target).abs().mean()
        return TensorDict({"loss_bc": self._reduce(loss), "action_error": error.detach()})
