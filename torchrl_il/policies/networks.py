"""Backbone networks, ignorant of TensorDict keys."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torchrl.modules import MLP

__all__ = ["ACTIVATIONS", "InputNormalizer", "fit_input_normalizers", "make_mlp"]

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "gelu": nn.GELU}


class InputNormalizer(nn.Module):
    """Standardizes inputs with fixed statistics: ``(x - loc) / scale``.

    Expert demonstrations concentrate in a thin region of state space (a balanced
    pole has near-zero velocities), so raw inputs leave the network unable to tell
    states apart; the statistics are fitted once on the training observations (see
    :func:`fit_input_normalizers`) and saved with the policy's state dict.
    """

    def __init__(self, num_features: int) -> None:
        super().__init__()
        self.register_buffer("loc", torch.zeros(num_features))
        self.register_buffer("scale", torch.ones(num_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.loc) / self.scale

    @torch.no_grad()
    def fit(self, x: torch.Tensor, *, min_scale: float = 1e-2) -> None:
        """Sets the statistics from a ``[N, num_features]`` batch.

        The scale is the larger of the standard deviation and a quarter of the
        range: demonstrations spend most steps at rest, so the standard deviation
        of, say, the distance to a target is tiny, and the rare large values at
        the start of each episode would otherwise land far outside the region the
        network sees most.
        """
        x = x.reshape(-1, self.loc.shape[-1]).float()
        spread = (x.amax(0) - x.amin(0)) / 4
        self.loc.copy_(x.mean(0))
        self.scale.copy_(torch.maximum(x.std(0), spread).clamp_min(min_scale))

def fit_input_normalizers(module: nn.Module, x: torch.Tensor) -> int:
    """Fits every :class:`InputNormalizer` inside ``module`` to ``x``; returns how many."""
    normalizers = [m for m in module.modules() if isinstance(m, InputNormalizer)]
    for m in normalizers:
        m.fit(x)
    return len(normalizers)


def make_mlp(
    in_features: int,
    out_features: int,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
) -> nn.Module:
    """An input normalizer followed by a TorchRL ``MLP``."""
    if activation not in ACTIVATIONS:
        raise ValueError(
            f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}"
        )
    return nn.Sequential(
        InputNormalizer(in_features),
        MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=list(num_cells),
            activation_class=ACTIVATIONS[activation],
        ),
    )
