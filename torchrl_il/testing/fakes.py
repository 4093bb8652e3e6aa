"""Fakes used by the tests; small and deterministic."""

from __future__ import annotations

import torch

from torchrl_il.experts.base import Expert

__all__ = ["CountingExpert"]


class CountingExpert(Expert):
    """Acts with the number of steps since its episode began, scaled to the bounds.

    Its only purpose is to check that expert state is carried from step to step and
    reset per environment at episode start.
    """

    state_shapes = {"count": ((1,), torch.float32)}

    def __init__(self, action_spec, *, scale: float = 0.01, **kwargs) -> None:
        super().__init__(action_spec, **kwargs)
        self.scale = scale

    def act(self, observation, state):
        count = state["count"]
        action = (count * self.scale).expand(*observation.shape[:-1], self.low.shape[-1])
        return action, {"count": count + 1}
