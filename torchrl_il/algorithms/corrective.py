"""``algo=bc_corrective``: BC with corrective labels on perturbed physics states.

The simulator counterpart of the side cameras of end-to-end driving (Bojarski et
al., 2016) and forest-trail drones (Giusti et al., 2016): each round's expert
demonstrations are accompanied by expert labels on states near them whose joint
positions and velocities were perturbed, so the learner sees how to recover
without ever being run (:class:`~torchrl_il.collectors.CorrectiveLabels`).
"""

from __future__ import annotations

from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import run_interactive
from torchrl_il.collectors import CorrectiveLabels

__all__ = ["run_bc_corrective"]


def run_bc_corrective(ctx: RunContext) -> dict:
    """Corrective BC over ``algo.rounds`` rounds."""
    algo = ctx.cfg.algo
    return run_interactive(ctx, CorrectiveLabels(fraction=algo.corrective_fraction,
                                                 position_scale=algo.position_scale,
                                                 velocity_scale=algo.velocity_scale))
