"""Evaluation: returns, normalized return, success and the expert-disagreement cost."""

from torchrl_il.evaluation.evaluate import (
    EvalResult,
    alive_mask,
    disagreement,
    episode_costs,
    evaluate,
    labelled_rollout,
    normalized_return,
    rollout,
)

__all__ = ["alive_mask", "disagreement", "episode_costs", "EvalResult", "evaluate", "labelled_rollout",
           "normalized_return", "rollout"]
