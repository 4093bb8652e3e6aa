"""The task registry: one entry per task, a Hydra ``env`` choice each.

A task is an environment, the scripted expert that solves it, and how success is
judged. The environment is a dm-control one (a suite task or a custom
``control.Environment`` built from its own MJCF), stepped in batches by
:class:`~torchrl_il.envs.BatchedDMControlEnv`, or any TorchRL environment (a gymnasium
task through ``GymEnv``, a user's own ``EnvBase``: see :mod:`torchrl_il.envs.torchrl_tasks`),
batched by TorchRL. Registering a task is one call to :func:`register_task`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from collections.abc import Callable
from typing import Literal

import torch

__all__ = [
    "BACKENDS",
    "SEEDS_TASK_ONLY",
    "TaskSpec",
    "action_bounds",
    "angle_dims",
    "episode_length",
    "register_task",
    "rollout_steps",
    "seeds_task_only",
    "get_task",
    "list_tasks",
    "load_suite",
    "observation_layout",
    "suite_builder",
    "velocity_dims",
]


def action_bounds(action_spec) -> tuple[torch.Tensor, torch.Tensor]:
    """The per-dimension ``(low, high)`` of a bounded action spec, batched or not, as float32."""
    dim = action_spec.shape[-1]
    low = action_spec.space.low.reshape(-1)[-dim:].clone().float()
    high = action_spec.space.high.reshape(-1)[-dim:].clone().float()
    return low, high


#: What a task's environment is: a dm-control ``control.Environment`` or any TorchRL ``EnvBase``.
BACKENDS = ("dm_control", "torchrl")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """Everything the library needs to know about one task.

    Args:
        name: the registry key, also the Hydra ``env`` choice (``"cartpole_swingup"``).
        builder: ``builder(seed) -> dm_control.rl.control.Environment``; the seed fixes the
            task's random state, as ``suite.load(..., task_kwargs={"random": seed})`` does.
            With ``backend="torchrl"``: ``builder() -> EnvBase``, one unbatched TorchRL
            environment, seeded with its ``set_seed``.
        expert: the scripted expert of a task registered by a user: a zero-argument
            factory of a controller, a callable mapping a batch of flat observations to
            actions; or, for an expert with memory, an
            :class:`~torchrl_il.experts.Expert` subclass, built as
            ``expert(action_spec, action_key=..., seed=...)``; or a TensorDict module
            reading ``"observation"`` and writing ``"action"``. ``None`` for the built-in
            tasks, whose experts :mod:`torchrl_il.experts.registry` pairs with them, and
            for a task whose expert is learned (``expert=learned``).
        success: optional ``success(x) -> bool tensor`` of each episode, ``None`` when
            the task defines no success; ``x`` is what ``success_from`` names.
        domain: the dm-control domain, ``None`` for a custom task.
        task: the dm-control task name within the domain, ``None`` for a custom task.
        success_from: what ``success`` reads: ``"rewards"``, the ``[..., T]`` per-step
            rewards (zero after an episode's end), or ``"observations"``, the
            ``[..., T, obs_dim]`` observations after each step (an episode's last one
            repeated after its end).
        outcomes: optional ``outcomes(observations) -> {name: [...] tensor}`` of
            per-episode outcomes beyond success (which side of an obstacle an
            episode took, say), on the same observations as ``success_from="observations"``;
            evaluation reports them episode by episode.
        action_repeat: control steps per agent step.
        angle_dims: the dims of the flat ``"observation"`` that hold raw hinge angles
            (radians, which an unlimited joint lets grow past +-pi); a learner sees
            them as ``(cos, sin)`` by default (:attr:`angles`). Empty where the task
            already encodes its angles periodically (cartpole, pendulum).
        collect_episode_steps: where interactive rounds cut the episodes they collect
            (the default of ``algo.episode_steps``): short where an episode is one
            short act (a reach), the full length where the whole episode matters.
        expert_kind: the task's own expert, the default of ``expert.kind``:
            ``"scripted"`` (its controller) or ``"learned"`` (a shipped SAC actor).
        backend: ``"dm_control"`` (``builder`` builds a ``control.Environment``) or
            ``"torchrl"`` (it builds a TorchRL ``EnvBase``). What needs dm-control's
            physics state (corrective labels, chunk labels from restored states) is
            refused on a ``"torchrl"`` task.
        batch_builder: ``"torchrl"`` only: ``batch_builder(num_envs) -> EnvBase``, a batch
            of the task's environments stepped as one (gymnasium's ``SyncVectorEnv`` in a
            ``GymWrapper``, say), seeded with its ``set_seed`` (environment ``i`` on seed
            ``seed + i``); ``None`` steps a TorchRL ``SerialEnv`` of ``builder``'s.
        time_limit: ``"torchrl"`` only: the task's episode length in steps, where the
            environment does not end its episodes itself (``make_env`` then truncates
            them); ``None`` where it does (a gymnasium ``TimeLimit``).
        control_rate: ``"torchrl"`` only: agent steps per second (the frame rate of a
            dataset export), ``None`` where unknown (30 is assumed).

    The last three are the task's defaults (:meth:`defaults`), which ``conf/env/<task>.yaml``
    states and a user overrides like any option; ``docs/defaults.md`` justifies each.
    """

    name: str
    builder: Callable[[int], object]
    expert: Callable[..., object] | None = None
    success: Callable[[torch.Tensor], torch.Tensor] | None = None
    domain: str | None = None
    task: str | None = None
    success_from: Literal["rewards", "observations"] = "rewards"
    outcomes: Callable[[torch.Tensor], dict[str, torch.Tensor]] | None = None
    action_repeat: int = 1
    angle_dims: tuple[int, ...] = ()
    collect_episode_steps: int = 250
    expert_kind: Literal["scripted", "learned"] = "scripted"
    backend: Literal["dm_control", "torchrl"] = "dm_control"
    batch_builder: Callable[[int], object] | None = None
    time_limit: int | None = None
    control_rate: float | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; valid backends: {', '.join(BACKENDS)}")
        if self.backend == "dm_control" and (self.batch_builder, self.time_limit, self.control_rate) != (
                None, None, None):
            raise ValueError("batch_builder, time_limit and control_rate are for backend='torchrl' tasks; a "
                             "dm-control task's builder states them")
        if self.time_limit is not None and self.time_limit < 1:
            raise ValueError(f"time_limit must be at least 1, got {self.time_limit}")
        if self.success_from not in ("rewards", "observations"):
            raise ValueError(
                f"success_from must be 'rewards' or 'observations', got {self.success_from!r}"
            )
        if self.expert_kind not in ("scripted", "learned"):
            raise ValueError(f"expert_kind must be 'scripted' or 'learned', got {self.expert_kind!r}")
        if self.collect_episode_steps < 1:
            raise ValueError(f"collect_episode_steps must be at least 1, got {self.collect_episode_steps}")

    @property
    def has_physics(self) -> bool:
        """Whether the task's environment is a dm-control one, whose physics state can be read and restored."""
        return self.backend == "dm_control"

    @property
    def angles(self) -> Literal["raw", "sincos"]:
        """How a learner sees the task's angles by default: ``"sincos"`` wherever it has raw ones."""
        return "sincos" if self.angle_dims else "raw"

    def defaults(self) -> dict[str, object]:
        """The task's defaults, as the ``env`` config node names them.

        Example:
            >>> get_task("reacher_hard").defaults()
            {'expert': 'scripted', 'angles': 'sincos', 'episode_steps': 50}
        """
        return {"expert": self.expert_kind, "angles": self.angles, "episode_steps": self.collect_episode_steps}


_TASKS: dict[str, TaskSpec] = {}

#: The attribute that marks a builder whose seed only seeds its task's random state
#: (``builder(seed)`` builds the same physics and task for every seed, the task's
#: ``numpy.random.RandomState`` aside), as dm-control's suite builders do. A batch of
#: such a builder's environments compiles its model once and copies it, and a
#: batch re-seeds in place (:meth:`BatchedDMControlEnv.reseed`) instead of rebuilding.
SEEDS_TASK_ONLY = "seeds_task_only"


def seeds_task_only(builder: Callable[[int], object]) -> Callable[[int], object]:
    """Marks ``builder`` as one whose seed only seeds its task's random state (see :data:`SEEDS_TASK_ONLY`)."""
    setattr(builder, SEEDS_TASK_ONLY, True)
    return builder



class _SuiteAssetNotice(logging.Filter):
    """Drops MuJoCo's notice that a dm-control suite model uses a deprecated attribute
    (``settotalmass`` in ``cheetah.xml``): the model is dm-control's, nothing a user can act on."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "compiler attribute 'settotalmass' is deprecated" not in record.getMessage()


@functools.cache
def _quiet_suite_assets() -> None:
    logging.getLogger("absl").addFilter(_SuiteAssetNotice())


def load_suite(domain: str, task: str, seed: int):
    """A dm-control suite task with task seed ``seed``, without dm-control's notices about its own models."""
    from dm_control import suite

    _quiet_suite_assets()
    return suite.load(domain, task, task_kwargs={"random": seed})


def suite_builder(domain: str, task: str) -> Callable[[int], object]:
    """Returns ``builder(seed)`` loading a dm-control suite task with that task seed."""

    @seeds_task_only
    def build(seed: int):
        return load_suite(domain, task, seed)

    return build


def register_task(spec: TaskSpec) -> TaskSpec:
    """Adds a task to the registry; a name can be registered once."""
    if spec.name in _TASKS:
        raise ValueError(f"task {spec.name!r} is already registered")
    _TASKS[spec.name] = spec
    return spec


def get_task(name: str) -> TaskSpec:
    """Looks a task up by name, with a one-line error naming the valid choices."""
    try:
        return _TASKS[name]
    except KeyError:
        raise ValueError(
            f"unknown task {name!r}; valid tasks: {', '.join(list_tasks())}"
        ) from None


def list_tasks(backend: str | None = None) -> list[str]:
    """The registered task names, sorted; with ``backend``, those of that backend only.

    Example:
        >>> "gym_pendulum" in list_tasks("torchrl"), "gym_pendulum" in list_tasks("dm_control")
        (True, False)
    """
    if backend is not None and backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    return sorted(name for name, spec in _TASKS.items() if backend is None or spec.backend == backend)


@functools.cache
def _observation_layout(name: str) -> tuple[tuple[str, int, int], ...]:
    # (entry, start, stop) of each observation entry; a task's name is registered
    # once, so its layout never changes.
    spec = get_task(name)
    if spec.backend == "torchrl":
        from torchrl_il.envs.torchrl_tasks import observation_sizes

        sizes = observation_sizes(spec)
    else:
        sizes = {key: math.prod(array_spec.shape) for key, array_spec in spec.builder(0).observation_spec().items()}
    layout = []
    start = 0
    for key, size in sizes.items():
        # A scalar entry (shape ()) counts one dimension.
        layout.append((key, start, start + size))
        start += size
    return tuple(layout)


def observation_layout(task: str) -> dict[str, slice]:
    """Where each dm-control observation entry lies in the task's flat ``"observation"``.

    The entries come in the order of the dm-control ``observation_spec()``, the
    order in which :func:`~torchrl_il.envs.make_env` concatenates them, each raveled
    (a scalar entry takes one dimension); a TorchRL task's are its environment's
    observation entries, in their spec's order. Computed once per task.

    Args:
        task: a registered task name.

    Returns:
        ``{entry: slice}``, in concatenation order; the slices tile the observation.

    Raises:
        ValueError: for an unknown task.

    Example:
        >>> observation_layout("cartpole_swingup")
        {'position': slice(0, 3, None), 'velocity': slice(3, 5, None)}
    """
    return {key: slice(start, stop) for key, start, stop in _observation_layout(task)}


@functools.cache
def episode_length(task: str) -> int:
    """The number of agent steps in one of the task's episodes (its time limit).

    Example:
        >>> episode_length("cheetah_run")  # 1000 control steps, 4 per agent step
        250
        >>> episode_length("gym_pendulum")  # gymnasium's TimeLimit
        200
    """
    spec = get_task(task)
    if spec.backend == "torchrl":
        from torchrl_il.envs.torchrl_tasks import time_limit

        return time_limit(spec)
    limit = spec.builder(0)._step_limit
    return int(round(limit)) if math.isfinite(limit) else 2**31 - 1


#: The steps an evaluation or a demonstration collection runs by default.
ROLLOUT_STEPS = 1000


def rollout_steps(task: str | None) -> int:
    """The steps an evaluation or a collection of whole episodes runs of ``task`` by default.

    1000, the longest dm-control episode; a TorchRL task's own episode length where it is
    shorter (``gym_pendulum``'s 200), so that its batches do not run episodes nobody reads.

    Example:
        >>> rollout_steps("cartpole_swingup"), rollout_steps("gym_pendulum"), rollout_steps(None)
        (1000, 200, 1000)
    """
    if task is None or get_task(task).backend != "torchrl":
        return ROLLOUT_STEPS
    return min(ROLLOUT_STEPS, episode_length(task))


def angle_dims(task: str) -> list[int]:
    """The indices of the flat ``"observation"`` that hold raw hinge angles.

    Example:
        >>> angle_dims("reacher_hard"), angle_dims("cartpole_swingup")
        ([0, 1], [])
    """
    return list(get_task(task).angle_dims)


def velocity_dims(task: str) -> list[int]:
    """The indices of the flat ``"observation"`` that hold the ``velocity`` entry.

    Args:
        task: a registered task name.

    Returns:
        The indices in increasing order; empty when the task has no ``velocity`` entry.

    Raises:
        ValueError: for an unknown task.

    Example:
        >>> velocity_dims("cartpole_swingup")
        [3, 4]
    """
    columns = observation_layout(task).get("velocity")
    return [] if columns is None else list(range(columns.start, columns.stop))
