"""Analysis: the compounding-error measurements, and the multimodal study."""

from torchrl_il.analysis.chain import simulate_chain
from torchrl_il.analysis.checkpoints import Checkpoint, held_out_eps, load_checkpoints, match_by_eps, state_drift
from torchrl_il.analysis.compounding import (
    ExponentFit,
    bc_worst_case_cost,
    cumulative_cost,
    cumulative_cost_band,
    fit_exponent,
    horizon_grid,
    survival_curve,
)

__all__ = [
    "Checkpoint",
    "held_out_eps",
    "load_checkpoints",
    "match_by_eps",
    "state_drift",
    "ExponentFit",
    "bc_worst_case_cost",
    "cumulative_cost",
    "cumulative_cost_band",
    "fit_exponent",
    "horizon_grid",
    "simulate_chain",
    "survival_curve",
]
