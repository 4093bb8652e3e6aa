"""``algo=dagger``: Dataset Aggregation (Ross, Gordon and Bagnell, 2011).

Round ``i`` runs the mixture ``beta_i * expert + (1 - beta_i) * learner``, the expert
labels every visited state, and the learner is retrained on everything so far
(:class:`~torchrl_il.collectors.BetaMixtureRollouts`). The beta schedule is the
config node ``algo.beta_schedule``, a :class:`~torchrl_il.collectors.BetaSchedule`
chosen with ``algo/beta_schedule=first_round|constant|linear|exponential``.
"""

from __future__ import annotations

from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import run_interactive
from torchrl_il.collectors import BetaMixtureRollouts
from torchrl_il.instantiate import instantiate

__all__ = ["run_dagger"]


def run_dagger(ctx: RunContext) -> dict:
    """DAgger over ``algo.rounds`` rounds with the configured beta schedule."""
    algo = ctx.cfg.algo
    return run_interactive(ctx, BetaMixtureRollouts(instantiate(algo.beta_schedule), mode=algo.mix_mode))
