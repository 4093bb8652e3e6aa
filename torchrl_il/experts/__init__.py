"""Experts: modules that label any state with the expert's action."""

from torchrl_il.experts.base import EXPERT_STATE, Expert, ScriptedExpert
from torchrl_il.experts.registry import EXPERT_KINDS, make_expert

__all__ = ["EXPERT_KINDS", "EXPERT_STATE", "Expert", "ScriptedExpert", "make_expert"]
