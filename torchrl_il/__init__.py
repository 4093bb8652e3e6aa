"""torchrl_il: imitation learning on TorchRL, TensorDict and dm-control.

The building blocks, usable without Hydra::

    from torchrl_il import (make_env, make_expert, collect_demonstrations, make_policy,
                            BehaviorCloningLoss, make_replay_buffer, BCTrainer, evaluate)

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

# The public names, imported on first use (PEP 562): ``import torchrl_il.io`` does not
# load the whole stack, and ``from torchrl_il import make_env`` loads only what it needs.
from torchrl_il.lazy import lazy_exports  # noqa: E402  (after MUJOCO_GL is set)

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "torchrl_il.collectors": ("MixturePolicy", "collect_corrective", "collect_demonstrations", "collect_rollouts",
                              "make_beta_schedule"),
    "torchrl_il.data": ("RoundStore", "load_demonstrations", "save_demonstrations", "split_by_episode"),
    "torchrl_il.envs": ("gym_task", "list_tasks", "make_env", "register_task", "torchrl_task"),
    "torchrl_il.evaluation": ("evaluate", "normalized_return"),
    "torchrl_il.experts": ("make_expert",),
    "torchrl_il.objectives": ("BehaviorCloningLoss", "build_learner", "make_loss"),
    "torchrl_il.policies": ("make_policy",),
    "torchrl_il.policies.backbones": ("build_policy",),
    "torchrl_il.trainers": ("BCTrainer", "make_replay_buffer"),
})
