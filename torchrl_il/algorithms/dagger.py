"""``algo=dagger``: Dataset Aggregation (Ross, Gordon and Bagnell, 2011).

Round ``i`` runs the mixture ``beta_i * expert + (1 - beta_i) * learner``, the expert
labels every visited state, and the learner is retrained on everything so far.
"""

from __future__ import annotations

import torch

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import InteractiveRun, RoundCollector, RoundData, run_interactive
from torchrl_il.collectors import make_beta_schedule
from torchrl_il.data.sources import DEMONSTRATION, ROLLOUT

__all__ = ["DAggerCollector", "ExpertCollector", "run_dagger"]


class DAggerCollector(RoundCollector):
    """Collects with the beta-mixture; every transition is labelled by the expert.

    Args:
        schedule: ``schedule(round) -> beta``.
        mode: draw who acts per ``"step"`` or per ``"episode"``.
    """

    def __init__(self, schedule, *, mode: str = "step") -> None:
        self.schedule = schedule
        self.mode = mode

    def collect(self, run: InteractiveRun, round_index: int) -> RoundData:
        beta = float(self.schedule(round_index))
        data = run.rollouts(run.mixture(round_index, beta=beta, mode=self.mode), round_index)
        source = DEMONSTRATION if beta >= 1.0 else ROLLOUT
        data.set(keys.SOURCE, torch.full((data.shape[0],), source, dtype=torch.long))
        steps = data.shape[0]
        expert_fraction = data.get(keys.EXPERT_ACTED).float().mean().item()
        return RoundData(data, expert_queries=steps, env_steps=steps, episodes=run.episodes_per_round,
                         info={"beta": beta, "expert_acted_fraction": expert_fraction})


class ExpertCollector(DAggerCollector):
    """The expert drives every round: plain demonstrations, collected round by round (BC)."""

    def __init__(self) -> None:
        super().__init__(make_beta_schedule("constant", beta0=1.0))


def run_dagger(ctx: RunContext) -> dict:
    """DAgger over ``algo.rounds`` rounds with the configured beta schedule."""
    algo = ctx.cfg.algo
    schedule = make_beta_schedule(algo.beta_schedule, beta0=algo.beta0, p=algo.p,
                                  rounds_to_zero=algo.rounds_to_zero)
    return run_interactive(ctx, DAggerCollector(schedule, mode=algo.mix_mode))
