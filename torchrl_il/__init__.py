"""torchrl_il: imitation learning on TorchRL, TensorDict and dm-control.

The building blocks, usable without Hydra::

    from torchrl_il import (make_env, make_expert, collect_demonstrations, make_policy,
                            BehaviorCloningLoss, BCTrainer, evaluate)

and for interactive imitation (DAgger and its relatives)::

    from torchrl_il import MixturePolicy, collect_rollouts, make_beta_schedule, RoundStore
"""

import os

__version__ = "0.1.0"

# Physics needs no rendering. Without a display, dm-control's default GLFW backend
# only warns that DISPLAY is missing, so it is switched off unless the user chose a
# backend (``MUJOCO_GL=egl`` or ``osmesa`` for offscreen rendering).
if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "disable"

from torchrl_il.algorithms import BCTrainer
from torchrl_il.collectors import MixturePolicy, collect_rollouts, make_beta_schedule
from torchrl_il.data import (
    RoundStore,
    collect_corrective,
    collect_demonstrations,
    load_demonstrations,
    save_demonstrations,
    split_by_episode,
)
from torchrl_il.envs import list_tasks, make_env, register_task
from torchrl_il.evaluation import evaluate, normalized_return
from torchrl_il.experts import make_expert
from torchrl_il.objectives import BehaviorCloningLoss, make_loss
from torchrl_il.policies import make_policy
from torchrl_il.policies.backbones import build_policy

__all__ = [
    "BCTrainer",
    "BehaviorCloningLoss",
    "build_policy",
    "MixturePolicy",
    "RoundStore",
    "collect_corrective",
    "collect_demonstrations",
    "collect_rollouts",
    "evaluate",
    "list_tasks",
    "load_demonstrations",
    "make_beta_schedule",
    "make_env",
    "make_expert",
    "make_loss",
    "make_policy",
    "normalized_return",
    "register_task",
    "save_demonstrations",
    "split_by_episode",
]
