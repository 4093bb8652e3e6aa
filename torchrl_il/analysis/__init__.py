"""Analysis: the studies behind the results page, from run folders to tables and figures.

One module per study: the compounding-error measurements (``compounding``, ``chain``,
``checkpoints``), the multimodal heads (``multimodal``), memory, history and copycat
behaviour (``nonmarkov``, ``memory``), and adversarial imitation (``adversarial``). The
studies read run folders through :class:`torchrl_il.run_dir.RunDir` and write their
sections of the page.
"""

from torchrl_il.analysis.chain import simulate_chain
from torchrl_il.analysis.checkpoints import Checkpoint, held_out_eps, load_checkpoints, match_by_eps, state_drift
from torchrl_il.analysis.compounding import (
    ExponentFit,
    bc_worst_case_cost,
    cumulative_cost,
    cumulative_cost_band,
    fit_exponent,
    fit_range,
    fit_up_to_one_over_eps,
    horizon_grid,
    on_policy_eps,
    survival_curve,
)
from torchrl_il.analysis.memory import post_cue_goal_accuracy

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
    "fit_range",
    "fit_up_to_one_over_eps",
    "horizon_grid",
    "on_policy_eps",
    "post_cue_goal_accuracy",
    "simulate_chain",
    "survival_curve",
]
