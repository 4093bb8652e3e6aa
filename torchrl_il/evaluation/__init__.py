"""Evaluation: returns, normalized return, success and the expert-disagreement cost."""

from torchrl_il.evaluation.evaluate import (
    EvalResult,
    disagreement,
    evaluate,
    normalized_return,
    rollout,
)

__all__ = ["EvalResult", "disagreement", "evaluate", "normalized_return", "rollout"]
