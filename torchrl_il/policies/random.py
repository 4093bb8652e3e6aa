"""The uniformly random policy: the zero of normalized return."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_il import keys

__all__ = ["UniformRandomPolicy"]


class UniformRandomPolicy(TensorDictModuleBase):
    """Draws actions uniformly within the bounds, from its own seeded generator.

    Args:
        action_spec: the bounded action spec.

    Keyword Args:
        seed: seeds the policy's generator (global RNG state is left alone).
        action_key: the entry written.
    """

    def __init__(self, action_spec: TensorSpec, *, seed: int = 0, action_key: str = keys.ACTION):
        super().__init__()
        self.low = action_spec.space.low.clone().float()
        self.high = action_spec.space.high.clone().float()
        self.generator = torch.Generator().manual_seed(seed)
        self.in_keys = [keys.OBSERVATION]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict.batch_size, *self.low.shape)
        u = torch.rand(shape, generator=self.generator)
        tensordict.set(self.out_keys[0], self.low + (self.high - self.low) * u)
        return tensordict
