"""Tasks from any TorchRL environment: a gymnasium task, a user's own ``EnvBase``.

A task whose ``TaskSpec.backend`` is ``"torchrl"`` builds its environment with TorchRL
rather than dm-control. Registering one is one call::

    from torchrl.envs import GymEnv
    register_task(gym_task("my_pendulum", "Pendulum-v1", expert=my_controller))
    register_task(torchrl_task("my_task", MyEnv, expert=my_policy_module, time_limit=100))

:func:`~torchrl_il.envs.make_env` gives such a task the entries every task has (one
float32 ``"observation"``, ``"step_count"``, ``"episode_reward"``, ``"is_init"``)
through TorchRL's transforms. Its batch (``num_envs``) is the task's ``batch_builder``
where it has one (a gymnasium task steps gymnasium's ``SyncVectorEnv`` as one TorchRL
environment), else TorchRL's ``SerialEnv`` of its environments; in both, environment
``i`` runs on seed ``seed + i``. What reads or restores dm-control's physics state
(corrective labels, chunk labels from restored states) is refused on these tasks.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import math
import warnings
from collections.abc import Callable, Iterator

from torchrl.envs import (
    CatTensors,
    DoubleToFloat,
    EnvBase,
    InitTracker,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)

from torchrl_il import keys
from torchrl_il.envs.registry import TaskSpec

__all__ = ["build_batch", "build_single", "gym_task", "observation_sizes", "seed_batch", "time_limit",
           "torchrl_task"]

#: The entries make_env adds to every task's environment; none of them is an observation of the task.
_ADDED = (keys.STEP_COUNT, keys.EPISODE_REWARD, keys.IS_INIT)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    # Building and stepping a gymnasium environment through TorchRL may warn about
    # what neither a user nor the task can change (its checker, spaces' precision).
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module=r"gymnasium(\..*)?$")
        warnings.filterwarnings("ignore", category=UserWarning, module=r"torchrl\.envs\.libs\.gym$")
        yield


class GymBuilder:
    """``GymBuilder(env_id)()`` is ``GymEnv(env_id, **kwargs)``, built quietly; picklable, unlike a lambda."""

    def __init__(self, env_id: str, **kwargs) -> None:
        self.env_id, self.kwargs = env_id, kwargs

    def __call__(self) -> EnvBase:
        from torchrl.envs import GymEnv

        with _quiet():
            return GymEnv(self.env_id, **self.kwargs)


class GymVectorBuilder:
    """``GymVectorBuilder(env_id)(n)``: gymnasium's ``SyncVectorEnv`` of ``n`` environments as one TorchRL env.

    Stepped in this process, with gymnasium's autoreset off: TorchRL resets each
    environment that is done (``"_reset"``), as it does a ``SerialEnv``'s.
    """

    def __init__(self, env_id: str, **kwargs) -> None:
        self.env_id, self.kwargs = env_id, kwargs

    def __call__(self, num_envs: int) -> EnvBase:
        import gymnasium
        from torchrl.envs import GymWrapper

        make = functools.partial(gymnasium.make, self.env_id, **self.kwargs)
        with _quiet():
            vector = gymnasium.vector.SyncVectorEnv([make] * num_envs,
                                                    autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED)
            return GymWrapper(vector)


def _takes_observations(fn: Callable) -> bool:
    # A plain controller takes the observations; a factory (a controller class) takes nothing.
    try:
        parameters = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    required = [p for p in parameters if p.default is p.empty
                and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(required) == 1


def _expert_entry(expert):
    """What ``TaskSpec.expert`` holds for ``expert``: a plain callable on observations becomes its factory."""
    from tensordict.nn import TensorDictModuleBase

    if expert is None or isinstance(expert, TensorDictModuleBase) or isinstance(expert, type):
        return expert
    if callable(expert) and _takes_observations(expert):
        return functools.partial(_same, expert)
    return expert


def _same(value):
    return value


def torchrl_task(
    name: str,
    builder: Callable[[], EnvBase],
    *,
    expert=None,
    batch_builder: Callable[[int], EnvBase] | None = None,
    time_limit: int | None = None,
    **spec_kwargs,
) -> TaskSpec:
    """The :class:`TaskSpec` of a task on any TorchRL environment, to pass to :func:`register_task`.

    Args:
        name: the registry key (and Hydra ``env`` choice).
        builder: ``builder() -> EnvBase``, one unbatched environment (an ``EnvBase``
            subclass itself, say); seeded with ``set_seed``. Its observation entries
            are concatenated into ``"observation"``, its action is ``"action"``, bounded.
        expert: the task's expert: a plain callable mapping a batch of observations to
            actions, a zero-argument factory of one (a controller class), an
            :class:`~torchrl_il.experts.Expert` subclass, or a TensorDict module reading
            ``"observation"`` and writing ``"action"``; ``None`` for none.
        batch_builder: ``batch_builder(num_envs) -> EnvBase``, the environments stepped
            as one; ``None`` for TorchRL's ``SerialEnv``.
        time_limit: the episode length, where the environment does not end episodes itself.
        **spec_kwargs: the other :class:`TaskSpec` fields (``success``,
            ``collect_episode_steps``, ``control_rate``, ...).

    Example:
        >>> from torchrl.envs import GymEnv
        >>> spec = torchrl_task("pendulum_serial", lambda: GymEnv("Pendulum-v1"),
        ...                     expert=lambda obs: -obs[..., 2:])
        >>> spec.backend, spec.batch_builder is None
        ('torchrl', True)
    """
    return TaskSpec(name, builder, expert=_expert_entry(expert), backend="torchrl", batch_builder=batch_builder,
                    time_limit=time_limit, **spec_kwargs)


def gym_task(name: str, env_id: str, *, expert=None, make_kwargs: dict | None = None, **spec_kwargs) -> TaskSpec:
    """The :class:`TaskSpec` of a gymnasium task (``gymnasium.make(env_id)``), to pass to :func:`register_task`.

    One environment is TorchRL's ``GymEnv(env_id)``; a batch is gymnasium's
    ``SyncVectorEnv`` wrapped by TorchRL (:class:`GymVectorBuilder`). The episode length
    is gymnasium's ``TimeLimit``. See :func:`torchrl_task` for ``expert`` and the rest.

    Args:
        name: the registry key.
        env_id: the gymnasium id (``"Pendulum-v1"``, ``"HalfCheetah-v5"``).
        make_kwargs: keyword arguments of ``gymnasium.make``.

    Example:
        >>> spec = gym_task("my_pendulum", "Pendulum-v1", control_rate=20.0)
        >>> spec.backend, spec.builder().batch_size
        ('torchrl', torch.Size([]))
    """
    make_kwargs = dict(make_kwargs or {})
    return torchrl_task(name, GymBuilder(env_id, **make_kwargs), expert=expert,
                        batch_builder=GymVectorBuilder(env_id, **make_kwargs), **spec_kwargs)


def _observation_keys(env: EnvBase) -> list:
    return [key for key in env.observation_spec.keys(True, True) if key not in _ADDED]


def observation_sizes(spec: TaskSpec) -> dict:
    """``{entry: size}`` of the task's observation entries, in its spec's order."""
    env = spec.builder()
    try:
        shape = env.observation_spec.shape
        return {key: math.prod(env.observation_spec[key].shape[len(shape):]) or 1 for key in _observation_keys(env)}
    finally:
        env.close()


def time_limit(spec: TaskSpec) -> int:
    """The task's episode length: its ``time_limit``, else its gymnasium ``TimeLimit``, else unbounded."""
    if spec.time_limit is not None:
        return spec.time_limit
    env = spec.builder()
    try:
        limit = getattr(getattr(getattr(env, "_env", None), "spec", None), "max_episode_steps", None)
    finally:
        env.close()
    return int(limit) if limit else 2**31 - 1


def _transformed(spec: TaskSpec, base: EnvBase, max_steps: int | None, extra: list) -> EnvBase:
    obs_keys = _observation_keys(base)
    transforms = []
    if obs_keys != [keys.OBSERVATION]:
        transforms.append(CatTensors(in_keys=obs_keys, out_key=keys.OBSERVATION, del_keys=True, sort=False))
    transforms += [DoubleToFloat(), StepCounter(max_steps=max_steps), RewardSum(), InitTracker(), *extra]
    env = TransformedEnv(base)
    for transform in transforms:
        env.append_transform(transform)
    return env


def build_single(spec: TaskSpec, seed: int, extra: list) -> EnvBase:
    """One environment of a TorchRL task on seed ``seed``, with ``make_env``'s entries and ``extra`` transforms."""
    with _quiet():
        env = _transformed(spec, spec.builder(), spec.time_limit, extra)
        env.set_seed(seed)
    return env


def build_batch(spec: TaskSpec, num_envs: int, seed: int, max_episode_steps: int | None, extra: list) -> EnvBase:
    """``num_envs`` environments of a TorchRL task as one, environment ``i`` on seed ``seed + i``."""
    limits = [limit for limit in (spec.time_limit, max_episode_steps) if limit is not None]
    with _quiet():
        base = spec.batch_builder(num_envs) if spec.batch_builder is not None else SerialEnv(num_envs, spec.builder)
        env = _transformed(spec, base, min(limits) if limits else None, extra)
        seed_batch(env, seed)
    return env


def seed_batch(env: EnvBase, seed: int) -> None:
    """Seeds a batch of :func:`build_batch`: environment ``i`` on seed ``seed + i``; reset it before it steps."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    with _quiet():
        if isinstance(base, SerialEnv):
            if base.is_closed:
                base.start()
            for i, sub in enumerate(base._envs):  # noqa: SLF001  (SerialEnv.set_seed chains hashed seeds)
                sub.set_seed(seed + i)
        else:
            base.set_seed(seed)
