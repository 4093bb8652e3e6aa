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

__all__ = ["simulate_chain"]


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
