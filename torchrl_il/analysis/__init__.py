"""Analysis: the compounding-error measurements behind imitation's horizon dependence."""

from torchrl_il.analysis.chain import simulate_chain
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
    "ExponentFit",
    "bc_worst_case_cost",
    "cumulative_cost",
    "cumulative_cost_band",
    "fit_exponent",
    "horizon_grid",
    "simulate_chain",
    "survival_curve",
]
