"""Backbone networks, ignorant of TensorDict keys."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from torch import nn
from torchrl.modules import MLP

__all__ = ["ACTIVATIONS", "make_mlp"]

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "gelu": nn.GELU}


def make_mlp(
    in_features: int,
    out_features: int,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
) -> nn.Module:
    """A TorchRL ``MLP`` with the named activation between hidden layers."""
    if activation not in ACTIVATIONS:
        raise ValueError(
            f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}"
        )
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(num_cells),
        activation_class=ACTIVATIONS[activation],
    )
