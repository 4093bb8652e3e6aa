"""The base of the multimodal heads' loss modules.

Every head of :mod:`torchrl_il.policies.multimodal` is trained by its own TorchRL
``LossModule``, a :class:`HeadLoss`; :func:`torchrl_il.objectives.make_loss` picks the
one that fits a policy. The outputs follow
:class:`~torchrl_il.objectives.BehaviorCloningLoss`: ``"loss_bc"`` (what the trainer
minimizes, with any other ``"loss_*"`` term) and the detached diagnostic
``"action_error"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_il import keys
from torchrl_il.objectives.bc import shrink_into_bounds
from torchrl_il.policies.chunking import CHUNK_HEADS
from torchrl_il.policies.multimodal.base import MultimodalPolicy

__all__ = ["HeadLoss", "MaximumLikelihoodLoss"]


class HeadLoss(LossModule):
    """Base of the loss modules of multimodal heads.

    Reads the observation and the label, moves the label ``label_margin`` inside the
    bounds (heads squashed by a tanh have no finite likelihood on the bounds), and
    hands tensors to :meth:`terms`.

    Args:
        actor_network: the head being trained.

    Keyword Args:
        label_margin: fraction of the half-range that labels are moved inside the bounds.
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read by the loss.

        Attributes:
            expert_action: the label. Defaults to ``"expert_action"``.
            observation: the policy's input. Defaults to ``"observation"``.
            chunk_is_pad: for a head of action chunks, ``[*B, k]``, True on the steps
                whose label ran past the end of its episode; read only where present
                (:meth:`HeadLoss.chunk_terms`). Defaults to ``"chunk_is_pad"``.
        """

        expert_action: NestedKey = keys.EXPERT_ACTION
        observation: NestedKey = keys.OBSERVATION
        chunk_is_pad: NestedKey = keys.CHUNK_IS_PAD

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_bc", "action_error"]

    def __init__(self, actor_network: MultimodalPolicy, *, label_margin: float = 1e-3) -> None:
        super().__init__()
        if not isinstance(actor_network, MultimodalPolicy):
            raise TypeError(f"{type(self).__name__} trains a MultimodalPolicy, got {type(actor_network).__name__}")
        self.actor_network = actor_network
        self.label_margin = label_margin

    @property
    def in_keys(self):
        return [self.tensor_keys.expert_action, self.tensor_keys.observation]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def terms(self, observation: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """The loss terms (scalars) for a batch of observations and labels."""
        raise NotImplementedError

    def chunk_terms(self, observation: torch.Tensor, action: torch.Tensor, pad: torch.Tensor) -> dict[str, torch.Tensor]:
        """The loss terms of a head of action chunks: labels ``[*B, k * d]``, the steps where
        ``pad [*B, k]`` is True adding nothing (heads that take chunks only)."""
        raise ValueError(f"{type(self).__name__} does not train action chunks; the heads that take them: "
                         f"{', '.join(CHUNK_HEADS)}")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        policy = self.actor_network
        observation = tensordict.get(self.tensor_keys.observation)
        target = tensordict.get(self.tensor_keys.expert_action)
        pad = tensordict.get(self.tensor_keys.chunk_is_pad, None)
        if self.label_margin > 0:
            low, high = policy.center - policy.half_width, policy.center + policy.half_width
            target = shrink_into_bounds(target, low, high, self.label_margin)
        out = self.terms(observation, target) if pad is None else self.chunk_terms(observation, target, pad)
        if "action_error" not in out:
            with torch.no_grad():
                out["action_error"] = (policy.sample(observation) - target).abs().mean()
        return TensorDict(out)


class MaximumLikelihoodLoss(HeadLoss):
    """The negative log-likelihood of the label, for heads with an exact density."""

    def terms(self, observation: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"loss_bc": -self.actor_network.log_prob(observation, action).mean()}
