"""``algo=hg_dagger``: expert-gated DAgger (HG-DAgger, Kelly et al., 2019).

The learner drives; a gate hands control to the expert while the learner goes
wrong, and only those takeover segments are labelled, so the labels are the
expert's own coherent corrections rather than its opinion on states it would not
have reached (:class:`~torchrl_il.collectors.GatedTakeovers`). ``gate: expert`` is
the expert's judgement (it watches every step); ``gate: ensemble``
(``algo=hg_dagger_ensemble``) is the learner's own uncertainty alone, the spread of
an ensemble of heads, which needs the expert only once it fires (EnsembleDAgger's
full rule, which also checks the expert's discrepancy and labels every step, is
``algo=ensemble_dagger``). Round 0 is plain demonstrations: there is no learner to
gate yet.
"""

from __future__ import annotations

from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import run_interactive
from torchrl_il.collectors import GATES, GatedTakeovers

__all__ = ["run_hg_dagger"]


def run_hg_dagger(ctx: RunContext) -> dict:
    """Expert-gated DAgger with ``algo.gate`` (``expert`` or ``ensemble``)."""
    algo = ctx.cfg.algo
    if algo.gate not in GATES:
        raise ValueError(f"unknown gate {algo.gate!r}; valid gates: {', '.join(GATES)}")
    ensemble = algo.ensemble_size if algo.gate == "ensemble" else 1
    strategy = GatedTakeovers(GATES[algo.gate](algo.threshold), hold=algo.hold, ensemble_size=ensemble,
                              max_steps_factor=algo.max_steps_factor)
    return run_interactive(ctx, strategy)
