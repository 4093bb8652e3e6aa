"""Fakes used by the tests; small and deterministic."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_il import keys
from torchrl_il.experts.base import Expert

__all__ = ["CountingExpert", "CountingLearner", "LEARNER_COUNT"]

#: The fake recurrent learner's hidden state entry.
LEARNER_COUNT = ("learner_state", "count")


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


class CountingLearner(TensorDictModuleBase):
    """A stand-in for a recurrent learner: acts with its step count since episode start.

    Its hidden state is ``("learner_state", "count")``, added to an env by
    :meth:`make_primer`, advanced on every call and reset where ``"is_init"`` is set,
    as TorchRL's recurrent modules do.
    """

    def __init__(self, action_spec, *, scale: float = 0.01) -> None:
        super().__init__()
        self.scale = scale
        self.action_dim = action_spec.shape[-1]
        self.in_keys = [keys.OBSERVATION, keys.IS_INIT, LEARNER_COUNT]
        self.out_keys = [keys.ACTION, (keys.NEXT, *LEARNER_COUNT)]

    def make_primer(self) -> TensorDictPrimer:
        return TensorDictPrimer(Composite({LEARNER_COUNT: Unbounded(shape=(1,))}), expand_specs=True)

    def forward(self, tensordict):
        observation = tensordict.get(keys.OBSERVATION)
        count = tensordict.get(LEARNER_COUNT, None)
        if count is None:
            count = torch.zeros(*observation.shape[:-1], 1)
        is_init = tensordict.get(keys.IS_INIT, None)
        if is_init is not None:
            count = torch.where(is_init, torch.zeros(()), count)
        tensordict.set(keys.ACTION, (count * self.scale).expand(*observation.shape[:-1], self.action_dim))
        tensordict.set((keys.NEXT, *LEARNER_COUNT), count + 1)
        return tensordict
