"""What an algorithm returns to the run: its final evaluation, data counts, timings and policy."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch import nn

__all__ = ["AlgorithmResult"]


@dataclass
class AlgorithmResult:
    """The outcome of one ``ALGORITHMS`` entry, from which the run writes ``results.json``.

    Attributes:
        eval: the final evaluation of the learner (``results.json``'s ``"eval"``).
        data: what was gathered: ``demo_episodes``, ``expert_labels`` and, by
            algorithm, ``expert_queries``, ``env_steps``, ``takeovers``, ``transitions``.
        policy: the trained policy (evaluated once more with sampling where
            ``eval.sample`` asks), or ``None``.
        train_s: seconds spent training.
        collect_s: seconds spent gathering data.
        step: the last gradient step (environment step for ``gail``), the step of the
            final metrics.
        rounds: the per-round records of an algorithm run in rounds, else ``None``.
        evaluations: evaluations along the run (``gail``: against environment steps),
            else ``None``.
        algo_settings: the settings that tell variants of one algorithm apart, else ``None``.

    Example:
        >>> result = AlgorithmResult(eval={"return_mean": 1.0}, data={"expert_labels": 10},
        ...                          policy=None, train_s=0.5, collect_s=0.1, step=100)
        >>> result.rounds is None
        True
    """

    eval: dict[str, Any]
    data: dict[str, Any]
    policy: nn.Module | None
    train_s: float
    collect_s: float
    step: int
    rounds: list[dict] | None = None
    evaluations: list[dict] | None = None
    algo_settings: dict[str, Any] | None = None
