"""Evaluation: returns, normalized return, success and the expert-disagreement cost."""

from torchrl_il.evaluation.evaluate import (
    EvalResult,
    LabelledPolicy,
    alive_mask,
    dataset_normalized_score,
    disagreement,
    episode_costs,
    evaluate,
    labelled_rollout,
    normalized_return,
    rollout,
)
from torchrl_il.evaluation.reference import ReferenceCache

__all__ = ["alive_mask", "dataset_normalized_score", "disagreement", "episode_costs", "EvalResult", "evaluate", "LabelledPolicy",
           "labelled_rollout", "normalized_return", "ReferenceCache", "rollout"]
