"""Backbones: what sits between the observation and the policy head.

``mlp`` (the default) feeds the observation to the head's own network; ``history``
feeds a window of the last k steps; ``lstm`` and ``gru`` feed the hidden output of
a recurrent cell. Each combines with every head of the ``policy`` group
(``policy=mog backbone=lstm``), and each can be told what the learner sees
(``backbone.observation=no_velocity``, ``backbone.previous_action=true``).
"""

from torchrl_il.policies.backbones.inputs import (
    LearnerInputs,
    add_previous_action,
    episode_positions,
    shift_in_episode,
)
from torchrl_il.policies.backbones.policy import (
    BACKBONES,
    OBSERVATIONS,
    BackbonePolicy,
    build_policy,
    make_backbone,
    policy_from_config,
)
from torchrl_il.policies.backbones.recurrent import RecurrentBackbone
from torchrl_il.policies.backbones.window import FEATURES, HISTORY, WindowBackbone

__all__ = [
    "BACKBONES",
    "FEATURES",
    "HISTORY",
    "OBSERVATIONS",
    "BackbonePolicy",
    "LearnerInputs",
    "RecurrentBackbone",
    "WindowBackbone",
    "add_previous_action",
    "build_policy",
    "episode_positions",
    "make_backbone",
    "policy_from_config",
    "shift_in_episode",
]
