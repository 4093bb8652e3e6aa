"""Collection with the expert in the loop: the expert/learner mixture, gates, beta schedules."""

from torchrl_il.collectors.gates import ACTION_SPREAD, GATES, EnsembleGate, ExpertGate, Gate
from torchrl_il.collectors.mixture import MIXTURE_STATE, MixturePolicy, add_primers
from torchrl_il.collectors.rollouts import TRANSITION_KEYS, collect_rollouts, make_multiprocess_collector
from torchrl_il.collectors.schedules import (
    BETA_SCHEDULES,
    BetaSchedule,
    ConstantBeta,
    ExponentialBeta,
    FirstRoundBeta,
    LinearBeta,
    make_beta_schedule,
)

__all__ = [
    "ACTION_SPREAD",
    "BETA_SCHEDULES",
    "BetaSchedule",
    "ConstantBeta",
    "EnsembleGate",
    "ExpertGate",
    "ExponentialBeta",
    "FirstRoundBeta",
    "GATES",
    "Gate",
    "LinearBeta",
    "MIXTURE_STATE",
    "MixturePolicy",
    "TRANSITION_KEYS",
    "add_primers",
    "collect_rollouts",
    "make_beta_schedule",
    "make_multiprocess_collector",
]
