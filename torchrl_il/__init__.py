"""torchrl_il: imitation learning on TorchRL, TensorDict and dm-control.

The building blocks, usable without Hydra::

    from torchrl_il import (make_env, make_expert, collect_demonstrations, make_policy,
                            BehaviorCloningLoss, make_replay_buffer, BCTrainer, evaluate)

and for interactive imitation (DAgger and its relatives)::

    from torchrl_il import MixturePolicy, collect_rollouts, make_beta_schedule, RoundStore
"""

import importlib
import importlib.util
import os

__version__ = "0.1.0"

# Physics needs no rendering. Without a display, dm-control's default GLFW backend
# only warns that DISPLAY is missing, so it is switched off unless the user chose a
# backend (``MUJOCO_GL=egl`` or ``osmesa`` for offscreen rendering).
if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "disable"

# The public names, imported on first use (PEP 562): ``import torchrl_il.io`` does not
# load the whole stack, and ``from torchrl_il import make_env`` loads only what it needs.
_PUBLIC = {
    "BCTrainer": "torchrl_il.trainers",
    "MixturePolicy": "torchrl_il.collectors",
    "collect_rollouts": "torchrl_il.collectors",
    "make_beta_schedule": "torchrl_il.collectors",
    "collect_corrective": "torchrl_il.collectors",
    "collect_demonstrations": "torchrl_il.collectors",
    "RoundStore": "torchrl_il.data",
    "load_demonstrations": "torchrl_il.data",
    "save_demonstrations": "torchrl_il.data",
    "split_by_episode": "torchrl_il.data",
    "list_tasks": "torchrl_il.envs",
    "make_env": "torchrl_il.envs",
    "register_task": "torchrl_il.envs",
    "evaluate": "torchrl_il.evaluation",
    "normalized_return": "torchrl_il.evaluation",
    "make_expert": "torchrl_il.experts",
    "BehaviorCloningLoss": "torchrl_il.objectives",
    "make_loss": "torchrl_il.objectives",
    "build_learner": "torchrl_il.objectives",
    "make_policy": "torchrl_il.policies",
    "build_policy": "torchrl_il.policies.backbones",
    "make_replay_buffer": "torchrl_il.trainers",
}


def __getattr__(name: str):
    module = _PUBLIC.get(name)
    if module is None:
        # A subpackage, as ``torchrl_il.envs`` after ``import torchrl_il``.
        if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
            return importlib.import_module(f"{__name__}.{name}")
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_PUBLIC])


__all__ = [
    "BCTrainer",
    "BehaviorCloningLoss",
    "build_learner",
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
    "make_replay_buffer",
    "normalized_return",
    "register_task",
    "save_demonstrations",
    "split_by_episode",
]
