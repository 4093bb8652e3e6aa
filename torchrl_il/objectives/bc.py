"""Behavioral cloning losses: maximum likelihood or regression on the expert's labels."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
)
from tensordict.utils import NestedKey
from torch import nn
from torch.nn import functional as F
from torchrl.objectives import LossModule

from torchrl_il import keys
from torchrl_il.policies.gaussian import tanh_normal_parts

__all__ = ["BehaviorCloningLoss", "shrink_into_bounds", "tanh_normal_log_prob"]

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
_LOG_2 = math.log(2.0)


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


def tanh_normal_log_prob(
    value: torch.Tensor,
    loc: torch.Tensor,
    scale: torch.Tensor,
    low: torch.Tensor | float = -1.0,
    high: torch.Tensor | float = 1.0,
) -> torch.Tensor:
    """Log-density of ``low + (high - low) * (tanh(z) + 1) / 2`` with ``z ~ N(loc, scale)``.

    The closed form of ``TanhNormal(loc, scale, low=low, high=high).log_prob(value)``
    (one event dimension, no ``tanh_loc``): the same change of variables without
    building distribution and transform objects, so a training step pays for tensor
    operations only.

    Args:
        value: points strictly inside ``(low, high)``, shape ``[..., d]``.
        loc: the Gaussian's mean before squashing, broadcastable to ``value``.
        scale: the Gaussian's standard deviation before squashing.
        low: lower action bound.
        high: upper action bound.

    Returns:
        The log-density summed over the last dimension, shape ``[...]``.

    Example:
        >>> import torch
        >>> tanh_normal_log_prob(torch.zeros(4, 2), torch.zeros(4, 2), torch.ones(4, 2)).shape
        torch.Size([4])
    """
    half_width = (high - low) / 2
    pre_tanh = torch.atanh((value - (high + low) / 2) / half_width)
    normal = -0.5 * ((pre_tanh - loc) / scale).pow(2) - scale.log() - _HALF_LOG_2PI
    # log |d tanh(z) / dz| in the overflow-free form TanhTransform uses.
    log_det = 2.0 * (_LOG_2 - pre_tanh - F.softplus(-2.0 * pre_tanh))
    log_half_width = half_width.log() if torch.is_tensor(half_width) else math.log(half_width)
    return (normal - log_det - log_half_width).sum(-1)


class BehaviorCloningLoss(LossModule):
    """Behavioral cloning (Pomerleau 1991): supervised learning of the expert's action.

    With a probabilistic actor (a ``ProbabilisticActor``) the loss is the negative
    log-likelihood of the expert's label; with a deterministic actor it is the mean
    squared error. TorchRL's ``BCLoss`` reads the prediction from the entry that
    holds the target, so it cannot keep the label ``"expert_action"`` apart from the
    executed ``"action"`` that DAgger also stores; this loss reads the target from its
    own key and keeps the actor's outputs where the actor writes them.

    For the actors this library builds (a tanh-Normal ``ProbabilisticActor`` over one
    ``TensorDictModule``, or a one-entry deterministic ``TensorDictModule``) the loss
    calls the underlying network on the observation tensor and, for the tanh-Normal,
    scores the label with :func:`tanh_normal_log_prob`: the same value as the actor's
    distribution, without the per-step cost of TensorDict copies and distribution
    objects. Other actors go through their TensorDict interface.

    Args:
        actor_network: the policy being trained.

    Keyword Args:
        label_margin: labels are moved this fraction of the half-range inside the
            bounds before scoring (see :func:`shrink_into_bounds`); 0 disables it.
        reduction: ``"mean"``, ``"sum"`` or ``"none"``.
        direct: call the actor's network on tensors where the actor allows it (see
            above); ``False`` always goes through the TensorDict interface.

    Returns (from ``forward``):
        ``"loss_bc"`` (differentiable) and the detached diagnostic ``"action_error"``
        (mean absolute error of the actor's deterministic action, or of its prediction).

    An actor of action chunks (built with ``chunk=k``) predicts ``[*B, k, d]`` and is
    scored against ``[*B, k, d]`` labels: each step of a chunk is one term, the steps
    where ``"chunk_is_pad"`` is True add nothing, and the mean is over the others.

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
            chunk_is_pad: for an actor of action chunks, ``[*B, k]``, True on the
                steps whose label ran past the end of its episode; read only where
                present. Defaults to ``"chunk_is_pad"``.
        """

        expert_action: NestedKey = keys.EXPERT_ACTION
        action: NestedKey = keys.ACTION
        chunk_is_pad: NestedKey = keys.CHUNK_IS_PAD

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_bc", "action_error"]

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        label_margin: float = 1e-3,
        reduction: Literal["mean", "sum", "none"] = "mean",
        direct: bool = True,
    ) -> None:
        super().__init__()
        self.actor_network = actor_network
        self.probabilistic = isinstance(actor_network, ProbabilisticTensorDictSequential)
        self.label_margin = label_margin
        self.reduction = reduction
        spec = actor_network.spec if self.probabilistic else None
        if spec is not None and self.label_margin > 0:
            if hasattr(spec, "keys"):
                action_spec = spec.get(self.tensor_keys.action, None)
                if action_spec is None:
                    # A chunk-predicting actor writes an entry of its own ("action_chunk").
                    (action_spec,) = [leaf for leaf in spec.values(True, True) if leaf is not None]
            else:
                action_spec = spec
            self.register_buffer("low", action_spec.space.low.clone().float(), persistent=False)
            self.register_buffer("high", action_spec.space.high.clone().float(), persistent=False)
        else:
            self.low = self.high = None
        self._direct_net: nn.Module | None = None
        self._direct_in_key: NestedKey | None = None
        if direct and self.probabilistic:
            head = tanh_normal_parts(actor_network)
            if head is not None:
                self._direct_net, self._direct_in_key, dist_low, dist_high = head
                self.register_buffer("dist_low", dist_low, persistent=False)
                self.register_buffer("dist_high", dist_high, persistent=False)
        elif (
            direct
            and type(actor_network) is TensorDictModule
            and len(actor_network.in_keys) == 1
            and len(actor_network.out_keys) == 1
        ):
            self._direct_net = actor_network.module
            self._direct_in_key = actor_network.in_keys[0]

    @property
    def in_keys(self):
        return [self.tensor_keys.expert_action, *self.actor_network.in_keys]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _reduce(self, loss: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        if valid is not None:
            loss = torch.where(valid, loss, torch.zeros((), dtype=loss.dtype))
            if self.reduction == "mean":
                return loss.sum() / valid.sum()
        if self.reduction == "mean":
            return loss.mean()
        if self.reduction == "sum":
            return loss.sum()
        return loss

    @staticmethod
    def _error(gap: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
        """The mean of ``|gap|``, over the steps of a chunk that are ``valid`` where given."""
        if valid is None:
            return gap.abs().mean()
        return (gap.abs().mean(-1) * valid).sum() / valid.sum()

    def _shrink(self, target: torch.Tensor) -> torch.Tensor:
        if self.low is None:
            return target
        return shrink_into_bounds(target, self.low, self.high, self.label_margin)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        target = tensordict.get(self.tensor_keys.expert_action)
        pad = tensordict.get(self.tensor_keys.chunk_is_pad, None)
        valid = None if pad is None else ~pad
        if self.probabilistic and self._direct_net is not None:
            loc, scale = self._direct_net(tensordict.get(self._direct_in_key))[:2]
            target = self._shrink(target)
            loss = -tanh_normal_log_prob(target, loc, scale, self.dist_low, self.dist_high)
            with torch.no_grad():
                center = (self.dist_high + self.dist_low) / 2
                mode = center + (self.dist_high - self.dist_low) / 2 * loc.tanh()
                error = self._error(mode - target, valid)
        elif self.probabilistic:
            dist = self.actor_network.get_dist(tensordict.copy())
            target = self._shrink(target)
            loss = -dist.log_prob(target)
            with torch.no_grad():
                error = self._error(dist.deterministic_sample - target, valid)
        else:
            if self._direct_net is not None:
                prediction = self._direct_net(tensordict.get(self._direct_in_key))
            else:
                prediction = self.actor_network(tensordict.copy()).get(self.tensor_keys.action)
            loss = (prediction - target).pow(2).sum(-1)
            error = self._error(prediction.detach() - target, valid)
        return TensorDict({"loss_bc": self._reduce(loss, valid), "action_error": error.detach()})
