"""``algo=ensemble_dagger``: EnsembleDAgger (Menda, Driggs-Campbell and Kochenderfer, 2019).

The learner is an ensemble of heads. It acts only while it is both sure (the spread
of its heads is under ``algo.spread_threshold``) and right (its action within
``algo.threshold`` of the expert's); otherwise the expert acts. The expert labels
every visited state and the rounds are aggregated as DAgger's are
(:class:`~torchrl_il.collectors.GatedRollouts` with an
:class:`~torchrl_il.collectors.EnsembleDAggerGate`). ``algo=hg_dagger_ensemble`` is
the spread-only relative that labels the takeovers alone.
"""

from __future__ import annotations

from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import run_interactive
from torchrl_il.collectors import EnsembleDAggerGate, GatedRollouts

__all__ = ["run_ensemble_dagger"]


def run_ensemble_dagger(ctx: RunContext) -> dict:
    """EnsembleDAgger over ``algo.rounds`` rounds with an ensemble of ``algo.ensemble_size`` heads."""
    algo = ctx.cfg.algo
    gate = EnsembleDAggerGate(algo.threshold, algo.spread_threshold)
    return run_interactive(ctx, GatedRollouts(gate, hold=algo.hold, ensemble_size=algo.ensemble_size))
