"""Tasks: dm-control and TorchRL environments, their registry and the batched fast path."""

from torchrl_il.envs.batched import BatchedDMControlEnv
from torchrl_il.envs.make import EnvSource, as_env, make_env, reseed_batch
from torchrl_il.envs.point_mass_obstacle import obstacle_outcome
from torchrl_il.envs.pool import EnvPool
from torchrl_il.envs.registry import (
    BACKENDS,
    TaskSpec,
    action_bounds,
    angle_dims,
    episode_length,
    get_task,
    list_tasks,
    observation_layout,
    register_task,
    rollout_steps,
    seeds_task_only,
    suite_builder,
    velocity_dims,
)
from torchrl_il.envs.torchrl_tasks import gym_task, torchrl_task
from torchrl_il.envs.transforms import PreviousAction
from torchrl_il.envs import tasks as _builtin_tasks  # noqa: F401  (registers the built-in tasks)

__all__ = [
    "BACKENDS",
    "BatchedDMControlEnv",
    "EnvPool",
    "EnvSource",
    "PreviousAction",
    "TaskSpec",
    "action_bounds",
    "angle_dims",
    "as_env",
    "episode_length",
    "get_task",
    "gym_task",
    "list_tasks",
    "make_env",
    "observation_layout",
    "obstacle_outcome",
    "register_task",
    "reseed_batch",
    "rollout_steps",
    "seeds_task_only",
    "suite_builder",
    "torchrl_task",
    "velocity_dims",
]
