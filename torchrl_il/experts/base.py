"""Experts as TensorDict modules: read ``"observation"``, write ``"expert_action"``.

An expert labels any batch of states, which is what DAgger needs, and acts as a
policy when its output key is ``"action"``. Experts that remember something across
steps (a delayed or smoothed expert, one that remembers a cue) keep that memory as
TensorDict entries under ``("expert_state", name)``: the entries are registered in
the environment by :meth:`Expert.make_primer`, reset per environment whenever
``"is_init"`` is set, and carried from step to step by TorchRL like a recurrent
policy's hidden state, so a batch of environments that reset at different times
stays correct.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_il import keys

__all__ = ["Expert", "ModuleExpert", "ScriptedExpert", "EXPERT_STATE"]

EXPERT_STATE = "expert_state"


class Expert(TensorDictModuleBase):
    """Base class of experts.

    Subclasses implement :meth:`act`, a pure function of a batch of observations and
    the expert's state, vectorized over the leading dimensions.

    Args:
        action_spec: the task's bounded action spec; actions are clipped to it.

    Keyword Args:
        observation_key: the entry read. Defaults to ``"observation"``.
        action_key: the entry written. Defaults to ``"expert_action"``; use
            ``"action"`` to run the expert as the acting policy.
    """

    #: name -> (shape, dtype) of each state entry; empty for a Markov expert.
    state_shapes: Mapping[str, tuple[tuple[int, ...], torch.dtype]] = {}

    def __init__(
        self,
        action_spec: TensorSpec,
        *,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.EXPERT_ACTION,
    ) -> None:
        super().__init__()
        self.action_spec = action_spec
        self.observation_key = observation_key
        self.action_key = action_key
        self.register_buffer("low", action_spec.space.low.clone().float(), persistent=False)
        self.register_buffer("high", action_spec.space.high.clone().float(), persistent=False)
        self.in_keys = [observation_key] + (
            [keys.IS_INIT, *self._state_keys()] if self.state_shapes else []
        )
        self.out_keys = [action_key] + [(keys.NEXT, *k) for k in self._state_keys()]

    def _state_keys(self) -> list[tuple[str, str]]:
        return [(EXPERT_STATE, name) for name in self.state_shapes]

    @property
    def is_stateful(self) -> bool:
        """Whether the expert keeps state across steps."""
        return bool(self.state_shapes)

    def act(
        self, observation: torch.Tensor, state: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Returns the actions for a batch of observations and the next state."""
        raise NotImplementedError

    def make_primer(self) -> TensorDictPrimer | None:
        """A transform that adds the expert's state entries to an environment (zeros at reset)."""
        if not self.state_shapes:
            return None
        spec = Composite(
            {
                EXPERT_STATE: Composite(
                    {
                        name: Unbounded(shape=shape, dtype=dtype)
                        for name, (shape, dtype) in self.state_shapes.items()
                    }
                )
            }
        )
        return TensorDictPrimer(spec, expand_specs=True)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.observation_key)
        state = {}
        if self.state_shapes:
            batch = observation.shape[:-1]
            is_init = tensordict.get(keys.IS_INIT, None)
            for name, (shape, dtype) in self.state_shapes.items():
                value = tensordict.get((EXPERT_STATE, name), None)
                if value is None:
                    value = torch.zeros(*batch, *shape, dtype=dtype)
                elif is_init is not None:
                    # A fresh episode starts from a clean state, whatever was carried.
                    mask = is_init.reshape(*batch, *([1] * len(shape)))
                    value = torch.where(mask, torch.zeros((), dtype=dtype), value)
                state[name] = value
        action, next_state = self.act(observation, state)
        tensordict.set(self.action_key, torch.clamp(action, self.low, self.high))
        for name, value in next_state.items():
            tensordict.set((keys.NEXT, EXPERT_STATE, name), value)
        return tensordict


class ScriptedExpert(Expert):
    """A Markov expert given by a controller: a function of the observation alone.

    Args:
        controller: maps a ``[..., obs_dim]`` float32 tensor to ``[..., act_dim]`` actions.
        action_spec: the task's action spec.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> env = make_env("cartpole_balance")
        >>> expert = make_expert("cartpole_balance", action_spec=env.action_spec)
        >>> expert(env.reset())["expert_action"].shape
        torch.Size([1])
    """

    def __init__(
        self,
        controller: Callable[[torch.Tensor], torch.Tensor],
        action_spec: TensorSpec,
        **kwargs,
    ) -> None:
        super().__init__(action_spec, **kwargs)
        self.controller = controller

    def act(self, observation, state):
        return self.controller(observation).to(torch.float32), {}


class ModuleExpert(Expert):
    """A Markov expert given by a TensorDict module (a trained policy, say) that writes ``"action"``.

    The module runs on a fresh TensorDict of the observations alone, so it neither
    reads nor leaves anything else; its action is written to the expert's key.

    Args:
        module: reads ``observation_key``, writes ``module_action_key``.
        action_spec: the task's action spec.
        module_action_key: where the module writes. Defaults to ``"action"``.

    Example:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> module = TensorDictModule(lambda obs: -obs[..., :1], in_keys=["observation"], out_keys=["action"])
        >>> expert = ModuleExpert(module, Bounded(-1.0, 1.0, shape=(1,)))
        >>> expert(TensorDict({"observation": torch.tensor([[0.5, 2.0]])}, [1]))["expert_action"]
        tensor([[-0.5000]])
    """

    def __init__(self, module: TensorDictModuleBase, action_spec: TensorSpec, *,
                 module_action_key: str = keys.ACTION, **kwargs) -> None:
        super().__init__(action_spec, **kwargs)
        self.module = module
        self.module_action_key = module_action_key

    def act(self, observation, state):
        tensordict = TensorDict({self.observation_key: observation}, batch_size=observation.shape[:-1])
        return self.module(tensordict).get(self.module_action_key).to(torch.float32), {}
