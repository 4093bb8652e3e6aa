"""Building a task's environment: one TorchRL env, or a batch of them for collection."""

from __future__ import annotations

from collections.abc import Callable
from typing import Union

from torchrl.envs import (
    CatTensors,
    Compose,
    DMControlEnv,
    DMControlWrapper,
    DoubleToFloat,
    EnvBase,
    InitTracker,
    RewardSum,
    StepCounter,
    TransformedEnv,
)

from torchrl_il import keys
from torchrl_il.envs.batched import BatchedDMControlEnv
from torchrl_il.envs.registry import get_task
from torchrl_il.envs.transforms import PreviousAction

__all__ = ["EnvSource", "as_env", "make_env", "reseed_batch"]

#: What a collection or evaluation function runs on: an environment, a factory that
#: builds one (TorchRL's ``create_env_fn``), or a registered task name as a shortcut.
EnvSource = Union[EnvBase, Callable[[], EnvBase], str]


def make_env(
    task: str,
    *,
    seed: int = 0,
    num_envs: int | None = None,
    max_episode_steps: int | None = None,
    previous_action: bool = False,
) -> EnvBase:
    """Builds the environment of a registered task.

    Both forms expose the same entries: one float32 ``"observation"`` (the task's
    observations concatenated in dm-control's order), a float32 ``"action"``,
    ``"step_count"``, ``"episode_reward"`` and ``"is_init"``.

    Args:
        task: a registered task name (see :func:`torchrl_il.envs.list_tasks`).
        seed: the task seed; with ``num_envs``, environment ``i`` gets ``seed + i``.
        num_envs: ``None`` for one TorchRL ``DMControlEnv`` with transforms (the
            reference path); an integer for a :class:`BatchedDMControlEnv` of that many
            environments stepped in one process (the fast path used for collection).
            A TorchRL task (``TaskSpec.backend="torchrl"``) is its own environment with
            the same transforms, and its batch the task's ``batch_builder`` or TorchRL's
            ``SerialEnv`` (:mod:`torchrl_il.envs.torchrl_tasks`).
        max_episode_steps: with ``num_envs``, cut episodes short (truncated) after this
            many steps; ``None`` keeps the task's own limit.
        previous_action: also expose ``"prev_action"``, the action executed at the
            previous step (zeros at each episode start), through
            :class:`~torchrl_il.envs.transforms.PreviousAction`; the batched form is
            then wrapped in a ``TransformedEnv``. ``"observation"`` is unchanged.

    Returns:
        A TorchRL environment.

    Example:
        >>> env = make_env("cartpole_swingup", seed=0)
        >>> env.rollout(3)["observation"].shape
        torch.Size([3, 5])
    """
    spec = get_task(task)
    if num_envs is not None and num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    if max_episode_steps is not None and num_envs is None:
        raise ValueError("max_episode_steps needs num_envs (the batched env)")
    if spec.backend == "torchrl":
        from torchrl_il.envs import torchrl_tasks

        extra = [PreviousAction()] if previous_action else []
        if num_envs is None:
            return torchrl_tasks.build_single(spec, seed, extra)
        return torchrl_tasks.build_batch(spec, num_envs, seed, max_episode_steps, extra)
    if num_envs is not None:
        env = BatchedDMControlEnv(
            spec.builder, num_envs, seed=seed, max_episode_steps=max_episode_steps
        )
        if previous_action:
            env = TransformedEnv(env, PreviousAction())
        return env
    if spec.domain is not None:
        # The task seed goes to suite.load; DMControlEnv.set_seed would reset the env
        # and so draw from the fresh random state before the first episode.
        base = DMControlEnv(spec.domain, spec.task, random=seed)
    else:
        base = DMControlWrapper(spec.builder(seed))
    obs_keys = list(base.observation_spec.keys())
    transforms = [
        # dm-control's order, as the batched env concatenates (CatTensors sorts by name
        # unless told not to, which would reorder a task whose entries are not sorted).
        CatTensors(in_keys=obs_keys, out_key=keys.OBSERVATION, del_keys=True, sort=False),
        DoubleToFloat(),
        StepCounter(),
        RewardSum(),
        InitTracker(),
    ]
    if previous_action:
        transforms.append(PreviousAction())
    env = TransformedEnv(base, Compose(*transforms))
    return env


def reseed_batch(env: EnvBase, seed: int) -> None:
    """Makes a batch of ``make_env(task, num_envs=...)`` start the episodes of one built on ``seed``.

    A :class:`BatchedDMControlEnv` is re-seeded in place
    (:meth:`~BatchedDMControlEnv.reseed`), a TorchRL task's batch through its
    environments' ``set_seed``; either must be reset before it steps.
    """
    if isinstance(env, BatchedDMControlEnv):
        env.reseed(seed)
    else:
        from torchrl_il.envs.torchrl_tasks import seed_batch

        seed_batch(env, seed)


def as_env(env: EnvSource, **make_env_kwargs) -> tuple[EnvBase, bool]:
    """The environment ``env`` stands for, and whether the caller built it.

    A task name is built with :func:`make_env` and ``make_env_kwargs``; a factory is
    called with no arguments; an environment is returned as it is. The caller closes
    what it built (the second value) and leaves a given environment open.

    Raises:
        TypeError: ``env`` is none of the three, or the factory built no ``EnvBase``.

    Example:
        >>> env, built = as_env("cartpole_swingup", num_envs=2)
        >>> env.batch_size, built
        (torch.Size([2]), True)
        >>> as_env(env)[1]
        False
    """
    if isinstance(env, str):
        return make_env(env, **make_env_kwargs), True
    if isinstance(env, EnvBase):
        return env, False
    if callable(env):
        built = env()
        if not isinstance(built, EnvBase):
            raise TypeError(f"the env factory {env!r} returned {type(built).__name__}, not a TorchRL EnvBase")
        return built, True
    raise TypeError(f"expected a TorchRL EnvBase, a factory of one or a task name, got {type(env).__name__}")
