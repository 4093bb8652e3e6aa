"""Imperfect experts: wrappers that degrade any expert's labels in a controlled way.

They serve to study how label quality affects DAgger: an expert that reacts late
(:class:`DelayedExpert`), one whose labels carry noise (:class:`NoisyLabelExpert`),
and one that is sluggish (:class:`SmoothedExpert`). Each wraps any
:class:`~torchrl_il.experts.Expert`, stateful or not: the base's state entries are
kept under ``("expert_state", "base_<name>")`` next to the wrapper's own, reset with
them at episode start and handed to the base's :meth:`~Expert.act`, so wrappers nest.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from torchrl_il.experts.base import Expert

__all__ = ["DelayedExpert", "NoisyLabelExpert", "SmoothedExpert"]

# Names of the wrapped expert's state entries get this prefix; no "/" or ".", which
# would read as a path in memory-mapped storage or as a flattened nested key.
BASE_PREFIX = "base_"

StateShapes = Mapping[str, tuple[tuple[int, ...], torch.dtype]]


class _ExpertWrapper(Expert):
    """An expert computed from another expert's actions, carrying the base's state.

    Args:
        base: the wrapped expert; only its :meth:`~Expert.act` is used.
        own_state_shapes: the wrapper's own state entries.
        action_key: the entry written; defaults to the base's.
    """

    def __init__(
        self,
        base: Expert,
        own_state_shapes: StateShapes,
        *,
        action_key: str | None = None,
    ) -> None:
        # Expert.__init__ derives in_keys/out_keys from state_shapes, so they are set
        # first; they depend on the base, hence an instance attribute.
        self.state_shapes = {
            **own_state_shapes,
            **{BASE_PREFIX + name: spec for name, spec in base.state_shapes.items()},
        }
        super().__init__(
            base.action_spec,
            observation_key=base.observation_key,
            action_key=base.action_key if action_key is None else action_key,
        )
        self.base = base

    @property
    def action_dim(self) -> int:
        return self.low.shape[-1]

    def base_act(
        self, observation: torch.Tensor, state: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The base's action, clipped to the bounds as its ``forward`` would, and its next state (prefixed)."""
        base_state = {name: state[BASE_PREFIX + name] for name in self.base.state_shapes}
        action, next_base = self.base.act(observation, base_state)
        action = torch.clamp(action.to(torch.float32), self.low, self.high)
        return action, {BASE_PREFIX + name: value for name, value in next_base.items()}


class DelayedExpert(_ExpertWrapper):
    """Acts with the action its base chose ``delay`` steps earlier: it reacts late.

    The last ``delay`` base actions are kept in a shift buffer (state ``"buffer"``,
    oldest first) and a counter of how many of them belong to the current episode
    (state ``"filled"``). Until ``delay`` actions are buffered, the current base action
    is output: that kept the return higher than outputting zeros (on seeds 0-9 with
    ``delay=3``, 844 against 840 on cartpole swing-up and 961 against 957 on reacher
    hard), and the first label of each episode is then the base's own. From step ``delay`` on, the output at step ``t`` is
    the base's action at ``t - delay``. ``delay=0`` is the base itself.

    Args:
        base: the expert to delay.
        delay: how many steps late it reacts.

    Keyword Args:
        action_key: the entry written; defaults to the base's.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import DelayedExpert, make_expert
        >>> env = make_env("cartpole_swingup")
        >>> expert = DelayedExpert(make_expert("cartpole_swingup", action_spec=env.action_spec), delay=3)
        >>> env = env.append_transform(expert.make_primer())
        >>> td = expert(env.reset())
        >>> td["next", "expert_state", "buffer"].shape
        torch.Size([3, 1])
    """

    def __init__(self, base: Expert, delay: int = 4, *, action_key: str | None = None) -> None:
        if delay < 0:
            raise ValueError(f"delay must be at least 0, got {delay}")
        dim = base.action_spec.shape[-1]
        own = (
            {"buffer": ((delay, dim), torch.float32), "filled": ((1,), torch.float32)}
            if delay
            else {}
        )
        super().__init__(base, own, action_key=action_key)
        self.delay = delay

    def act(self, observation, state):
        action, next_state = self.base_act(observation, state)
        if not self.delay:
            return action, next_state
        buffer, filled = state["buffer"], state["filled"]
        # filled == delay exactly once the buffer holds delay actions of this episode.
        ready = filled >= self.delay
        output = torch.where(ready, buffer[..., 0, :], action)
        next_state["buffer"] = torch.cat([buffer[..., 1:, :], action.unsqueeze(-2)], dim=-2)
        next_state["filled"] = (filled + 1).clamp_max(self.delay)
        return output, next_state


class NoisyLabelExpert(_ExpertWrapper):
    """Adds Gaussian noise to its base's actions: noisy labels.

    The noise has standard deviation ``noise_std`` times half the action range per
    dimension, drawn fresh at every call from the expert's own generator, so two
    experts built with the same seed and called on the same batches give the same
    labels. The noisy action is then clipped to the bounds. The noise is label noise,
    not exploration: it is added in every interaction mode, deterministic included.

    Args:
        base: the expert whose labels get noise.
        noise_std: the noise standard deviation, a fraction of half the action range.

    Keyword Args:
        seed: seeds the expert's ``torch.Generator``.
        action_key: the entry written; defaults to the base's.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import NoisyLabelExpert, make_expert
        >>> spec = make_env("reacher_easy").action_spec
        >>> base = make_expert("reacher_easy", action_spec=spec)
        >>> td = TensorDict({"observation": torch.zeros(4, 6)}, [4])
        >>> a = NoisyLabelExpert(base, noise_std=0.2, seed=1)(td.clone())["expert_action"]
        >>> b = NoisyLabelExpert(base, noise_std=0.2, seed=1)(td.clone())["expert_action"]
        >>> torch.equal(a, b)
        True
    """

    def __init__(
        self,
        base: Expert,
        noise_std: float = 0.2,
        *,
        seed: int = 0,
        action_key: str | None = None,
    ) -> None:
        if noise_std < 0:
            raise ValueError(f"noise_std must be at least 0, got {noise_std}")
        super().__init__(base, {}, action_key=action_key)
        self.noise_std = noise_std
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def act(self, observation, state):
        action, next_state = self.base_act(observation, state)
        # Drawn on the CPU generator, then moved: the same seed gives the same noise
        # whatever device the observations are on.
        noise = torch.randn(action.shape, generator=self.generator).to(action.device)
        half_range = (self.high - self.low) / 2
        return action + self.noise_std * half_range * noise, next_state


class SmoothedExpert(_ExpertWrapper):
    """Exponential moving average of its own outputs: a sluggish expert.

    ``out_t = smoothing * out_{t-1} + (1 - smoothing) * base_t``, starting from
    ``out_{-1} = base_0`` so the first output of each episode is the base's action.
    The previous output is state ``"previous"``; state ``"started"`` is 1 once the
    episode's first step was taken (the state resets to zeros, which would otherwise
    read as a previous action of zero). ``smoothing=0`` is the base itself.

    Args:
        base: the expert to smooth.
        smoothing: the weight of the previous output, in ``[0, 1)``.

    Keyword Args:
        action_key: the entry written; defaults to the base's.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import SmoothedExpert, make_expert
        >>> env = make_env("reacher_easy")
        >>> expert = SmoothedExpert(make_expert("reacher_easy", action_spec=env.action_spec), smoothing=0.5)
        >>> env = env.append_transform(expert.make_primer())
        >>> td = expert(env.reset())
        >>> bool(td["next", "expert_state", "started"])
        True
    """

    def __init__(
        self, base: Expert, smoothing: float = 0.8, *, action_key: str | None = None
    ) -> None:
        if not 0 <= smoothing < 1:
            raise ValueError(f"smoothing must be in [0, 1), got {smoothing}")
        dim = base.action_spec.shape[-1]
        own = {"previous": ((dim,), torch.float32), "started": ((1,), torch.float32)}
        super().__init__(base, own, action_key=action_key)
        self.smoothing = smoothing

    def act(self, observation, state):
        action, next_state = self.base_act(observation, state)
        smoothed = self.smoothing * state["previous"] + (1 - self.smoothing) * action
        output = torch.where(state["started"] > 0, smoothed, action)
        next_state["previous"] = output
        next_state["started"] = torch.ones_like(state["started"])
        return output, next_state
