"""A deterministic policy: an MLP squashed onto the action range."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.envs.registry import action_bounds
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
    chunk: int = 1,
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> TensorDictModule:
    """An MLP whose tanh output is rescaled to the action bounds, trained by regression.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths.
        activation: hidden activation.
        chunk: the actions predicted at once; above 1 the MLP outputs ``chunk *
            action_dim`` values and the module writes ``[*B, chunk, action_dim]`` (an
            action chunk, which :class:`~torchrl_il.policies.ActionChunkPolicy` executes).
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_deterministic_policy(Unbounded(shape=(5,)), Bounded(-1, 1, shape=(1,)))
        >>> from tensordict import TensorDict
        >>> policy(TensorDict({"observation": torch.zeros(2, 5)}, [2]))["action"].shape
        torch.Size([2, 1])
    """
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1, got {chunk}")
    act_dim = action_spec.shape[-1]
    low, high = action_spec.space.low.clone(), action_spec.space.high.clone()
    layers = [make_mlp(observation_spec.shape[-1], chunk * act_dim, num_cells=num_cells, activation=activation)]
    if chunk > 1:
        layers.append(nn.Unflatten(-1, (chunk, act_dim)))
        low, high = action_bounds(action_spec)
    net = nn.Sequential(*layers, BoundedTanh(low, high))
    return TensorDictModule(net, in_keys=[observation_key], out_keys=[action_key])
