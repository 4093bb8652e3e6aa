"""Experts: modules that label any state with the expert's action."""

from torchrl_il.experts.base import EXPERT_STATE, Expert, ModuleExpert, ScriptedExpert
from torchrl_il.experts.imperfect import DelayedExpert, NoisyLabelExpert, SmoothedExpert
from torchrl_il.experts.registry import (
    EXPERT_KINDS,
    SCRIPTED_EXPERTS,
    expert_options,
    has_scripted_expert,
    make_expert,
    scripted_expert,
)

__all__ = [
    "EXPERT_KINDS",
    "EXPERT_STATE",
    "SCRIPTED_EXPERTS",
    "DelayedExpert",
    "Expert",
    "ModuleExpert",
    "NoisyLabelExpert",
    "ScriptedExpert",
    "SmoothedExpert",
    "expert_options",
    "has_scripted_expert",
    "make_expert",
    "scripted_expert",
]
