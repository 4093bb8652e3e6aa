"""A chain MDP where the compounding-error bound is exact (Ross and Bagnell's worst case).

The expert walks a chain of states; one wrong action leaves the chain into states it
never visits, from which there is no way back. A behavioral-cloning learner trained
on the expert's states errs there with probability ``eps`` (injected as execution
noise: a tabular learner makes no mistake on states it has seen) and with
probability ``q`` on the states off the chain, which it never saw. A DAgger learner
was trained on its own distribution, so it errs with ``eps`` everywhere. Simulated
exactly, vectorized over rollouts.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_il.experts.base import Expert

__all__ = ["ChainEnv", "ChainExpert", "ExecutionNoise", "simulate_chain"]


def simulate_chain(
    learner: Literal["bc", "dagger"],
    *,
    eps: float,
    q: float,
    horizon: int,
    rollouts: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Per-step costs ``[rollouts, horizon]`` (1 where the learner's action is a mistake).

    Args:
        learner: ``"bc"`` (errs with ``q`` once off the chain) or ``"dagger"``
            (errs with ``eps`` on every state).
        eps: mistake probability on the expert's states.
        q: mistake probability off them (``"bc"`` only).
        horizon: steps per rollout.
        rollouts: independent rollouts.
        generator: random numbers.

    Example:
        >>> cost = simulate_chain("bc", eps=0.01, q=0.5, horizon=50, rollouts=100)
        >>> cost.shape
        torch.Size([100, 50])
    """
    if learner not in ("bc", "dagger"):
        raise ValueError(f"learner must be 'bc' or 'dagger', got {learner!r}")
    u = torch.rand(rollouts, horizon, generator=generator, dtype=torch.float64)
    if learner == "dagger":
        return (u < eps).float()
    cost = torch.zeros(rollouts, horizon)
    off_chain = torch.zeros(rollouts, dtype=torch.bool)
    for t in range(horizon):
        mistake = torch.where(off_chain, u[:, t] < q, u[:, t] < eps)
        cost[:, t] = mistake.float()
        off_chain |= mistake
    return cost


class ChainEnv(EnvBase):
    """The chain MDP as a batched TorchRL environment, for the library's own learners.

    Observation ``[on_chain, x]`` with ``x ~ U(-1, 1)`` drawn afresh each step. On the
    chain the expert's action is ``+1``; an executed action more than the
    disagreement tolerance from it leaves the chain for good. Off the chain the
    expert's action is ``clamp(2x, -1, 1)``, a smooth skill that only data from
    there teaches: a learner that never saw it errs there with ``q`` about 0.7
    (wherever its chain action ``+1`` is more than the tolerance off). Episodes
    last ``horizon`` steps; the reward is 1 per step on the chain.

    Args:
        num_envs: environments stepped together.
        horizon: steps per episode.
        tolerance: the disagreement tolerance (a fraction of the action range 2).
        generator: random numbers for ``x``.
    """

    def __init__(self, num_envs: int, *, horizon: int, tolerance: float = 0.1,
                 generator: torch.Generator | None = None) -> None:
        super().__init__(batch_size=torch.Size([num_envs]))
        self.horizon = horizon
        self.tolerance = tolerance
        self.generator = generator
        n = num_envs
        self.observation_spec = Composite(
            observation=Unbounded(shape=(n, 2)),
            is_init=Categorical(2, shape=(n, 1), dtype=torch.bool),
            step_count=Unbounded(shape=(n, 1), dtype=torch.int64),
            shape=(n,),
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, 1))
        self.reward_spec = Unbounded(shape=(n, 1))
        done = Categorical(2, shape=(n, 1), dtype=torch.bool)
        self.done_spec = Composite(done=done, terminated=done.clone(), truncated=done.clone(), shape=(n,))
        self._on_chain = torch.ones(n, dtype=torch.bool)
        self._t = torch.zeros(n, dtype=torch.int64)

    def _observation(self) -> torch.Tensor:
        x = torch.rand(self.batch_size[0], generator=self.generator) * 2 - 1
        return torch.stack([self._on_chain.float(), x], -1)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones(self.batch_size[0], dtype=torch.bool) if reset is None else reset.reshape(-1)
        self._on_chain[mask] = True
        self._t[mask] = 0
        obs = self._observation()
        if tensordict is not None and reset is not None and "observation" in tensordict.keys():
            obs = torch.where(mask.unsqueeze(-1), obs, tensordict.get("observation"))
        false = torch.zeros(self.batch_size[0], 1, dtype=torch.bool)
        return TensorDict({"observation": obs, "is_init": mask.unsqueeze(-1).clone(),
                           "step_count": self._t.unsqueeze(-1).clone(), "done": false,
                           "terminated": false.clone(), "truncated": false.clone()}, self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(-1)
        off = ((action - 1.0).abs() / 2) > self.tolerance
        reward = self._on_chain.float()
        self._on_chain &= ~off
        self._t += 1
        truncated = (self._t >= self.horizon).unsqueeze(-1)
        return TensorDict({"observation": self._observation(), "reward": reward.unsqueeze(-1),
                           "done": truncated.clone(), "terminated": torch.zeros_like(truncated),
                           "truncated": truncated, "is_init": torch.zeros_like(truncated),
                           "step_count": self._t.unsqueeze(-1).clone()}, self.batch_size)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.generator = torch.Generator().manual_seed(seed)


class ChainExpert(Expert):
    """``+1`` on the chain, ``clamp(2x, -1, 1)`` off it."""

    def act(self, observation, state):
        on_chain, x = observation[..., :1], observation[..., 1:]
        return torch.where(on_chain > 0.5, torch.ones_like(x), (2 * x).clamp(-1.0, 1.0)), {}


class ExecutionNoise(TensorDictModuleBase):
    """Executes a mistake with probability ``eps``: the action is replaced by the opposite extreme.

    Injected mistakes stand for the errors a learner makes on states it was trained
    on (a tabular learner makes none), so ``eps`` is known exactly.
    """

    def __init__(self, policy: TensorDictModuleBase, *, eps: float, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.policy = policy
        self.eps = eps
        self.generator = generator
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.policy(tensordict)
        action = tensordict.get("action")
        flip = torch.rand(action.shape[:-1] + (1,), generator=self.generator) < self.eps
        opposite = torch.where(action > 0, -1.0, 1.0)
        tensordict.set("action", torch.where(flip, opposite, action))
        return tensordict
