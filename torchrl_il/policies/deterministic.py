"""A deterministic policy: an MLP squashed onto the action range."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.policies.networks import make_mlp

__all__ = ["BoundedTanh", "make_deterministic_policy"]


class BoundedTanh(nn.Module):
    """Maps reals onto ``[low, high]`` with a tanh."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("center", ((high + low) / 2).float())
        self.register_buffer("half_width", ((high - low) / 2).float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.center + self.half_width * torch.tanh(x)


def make_deterministic_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> TensorDictModule:
    """An MLP whose tanh output is rescaled to the action bounds, trained by regression.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_deterministic_policy(Unbounded(shape=(5,)), Bounded(-1, 1, shape=(1,)))
        >>> from tensordict import TensorDict
        >>> policy(TensorDict({"observation": torch.zeros(2, 5)}, [2]))["action"].shape
        torch.Size([2, 1])
    """
    low, high = action_spec.space.low.clone(), action_spec.space.high.clone()
    net = nn.Sequential(
        make_mlp(observation_spec.shape[-1], action_spec.shape[-1], num_cells=num_cells, activation=activation),
        BoundedTanh(low, high),
    )
    return TensorDictModule(net, in_keys=[observation_key], out_keys=[action_key])
