"""Looking up a task's expert by kind, and the built-in tasks' scripted experts."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.envs.registry import get_task
from torchrl_il.experts.base import Expert, ModuleExpert, ScriptedExpert
from torchrl_il.experts.learned import LearnedExpert
from torchrl_il.experts.imperfect import DelayedExpert, NoisyLabelExpert, SmoothedExpert
from torchrl_il.experts.scripted import (
    CartpoleBalanceController,
    CartpoleSwingupController,
    GymPendulumController,
    PendulumSwingupController,
    PointMassController,
    PointMassCueExpert,
    PointMassObstacleExpert,
    ReacherController,
)

__all__ = ["EXPERT_KINDS", "SCRIPTED_EXPERTS", "expert_options", "has_scripted_expert", "make_expert",
           "scripted_expert"]

#: The built-in tasks' scripted experts (``cheetah_run`` and ``walker_walk`` have none:
#: their experts are learned). A task registered by a user names its own in ``TaskSpec.expert``.
SCRIPTED_EXPERTS: dict[str, Any] = {
    "cartpole_balance": CartpoleBalanceController,
    "cartpole_swingup": CartpoleSwingupController,
    "pendulum_swingup": PendulumSwingupController,
    "point_mass_easy": PointMassController,
    "reacher_easy": ReacherController,
    "reacher_hard": ReacherController,
    "point_mass_obstacle": PointMassObstacleExpert,
    "point_mass_cue": PointMassCueExpert,
    "gym_pendulum": GymPendulumController,
}


def scripted_expert(task: str) -> Any:
    """The scripted expert of a registered task (``TaskSpec.expert``, else the built-in one), or ``None``."""
    return get_task(task).expert or SCRIPTED_EXPERTS.get(task)


def has_scripted_expert(task: str) -> bool:
    """Whether a registered task has a scripted expert (else its expert is learned)."""
    return scripted_expert(task) is not None

EXPERT_KINDS = ("scripted", "learned", "delayed", "noisy", "smoothed")

# The options of make_expert that an expert config node carries, one per field.
_OPTION_NAMES = ("delay", "noise_std", "smoothing", "path")


def make_expert(
    task: str,
    kind: str | None = None,
    *,
    action_spec: TensorSpec,
    action_key: str = keys.EXPERT_ACTION,
    delay: int = 4,
    noise_std: float = 0.2,
    smoothing: float = 0.8,
    path: str | None = None,
    seed: int = 0,
) -> Expert:
    """Builds the expert of a registered task.

    The imperfect kinds wrap the task's own expert (its scripted controller, or the
    learned one on a task that has no controller); each reads only its own option and
    ignores the others, so one set of options serves every kind.

    Args:
        task: a registered task name.
        kind: which expert; ``None``, the task's own (``TaskSpec.expert_kind``, which
            ``env.expert`` states); ``"scripted"`` (a hand-designed controller), ``"learned"``
            (a SAC actor, :class:`~torchrl_il.experts.learned.LearnedExpert`), or the
            task's expert made imperfect: ``"delayed"``
            (:class:`~torchrl_il.experts.DelayedExpert`), ``"noisy"``
            (:class:`~torchrl_il.experts.NoisyLabelExpert`) or ``"smoothed"``
            (:class:`~torchrl_il.experts.SmoothedExpert`).
        action_spec: the task's action spec (``env.action_spec``).
        action_key: where the expert writes; ``"action"`` makes it the acting policy.
        delay: steps of delay of ``"delayed"``.
        noise_std: noise std of ``"noisy"``, a fraction of half the action range.
        smoothing: weight of the previous output of ``"smoothed"``, in ``[0, 1)``.
        path: ``"learned"`` only: an exported expert's ``.pt``; ``None`` is the one
            shipped for the task.
        seed: seeds the noise of ``"noisy"``, and the coins of a task's expert that
            draws any (``point_mass_obstacle``).

    Returns:
        An :class:`~torchrl_il.experts.Expert`.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> spec = make_env("reacher_easy").action_spec
        >>> type(make_expert("reacher_easy", "delayed", action_spec=spec, delay=2)).__name__
        'DelayedExpert'
    """
    if kind is None:
        kind = get_task(task).expert_kind
    if kind not in EXPERT_KINDS:
        raise ValueError(f"unknown expert kind {kind!r}; valid kinds: {', '.join(EXPERT_KINDS)}")
    factory = scripted_expert(task)
    if kind == "scripted" and factory is None:
        raise ValueError(f"task {task!r} has no scripted expert; its expert is learned: use expert=learned")
    if path is not None and kind != "learned":
        raise ValueError("expert.path is for expert=learned only")
    # The task's own expert, which the imperfect kinds wrap.
    if kind == "learned" or factory is None:
        base = LearnedExpert(action_spec, task=task, path=path, action_key=action_key)
    elif isinstance(factory, type) and issubclass(factory, Expert):
        base = factory(action_spec, action_key=action_key, seed=seed)
    elif isinstance(factory, TensorDictModuleBase):
        base = ModuleExpert(factory, action_spec, action_key=action_key)
    else:
        base = ScriptedExpert(factory(), action_spec, action_key=action_key)
    if kind == "delayed":
        return DelayedExpert(base, delay)
    if kind == "noisy":
        return NoisyLabelExpert(base, noise_std, seed=seed)
    if kind == "smoothed":
        return SmoothedExpert(base, smoothing)
    return base


def expert_options(cfg: Mapping[str, Any], *, seed: int | None = None) -> dict[str, Any]:
    """The keyword arguments of :func:`make_expert` that an ``expert`` config node sets.

    Args:
        cfg: the ``expert`` node (an :class:`~torchrl_il.config.ExpertConfig`).
        seed: the seed of the noisy expert's noise, where the run has one to give.

    Returns:
        ``delay``, ``noise_std`` and ``smoothing`` (those the node has), plus ``seed``
        when given; ``kind`` is left out, it is :func:`make_expert`'s second argument.

    Example:
        >>> from omegaconf import OmegaConf
        >>> from torchrl_il.config import ExpertConfig
        >>> expert_options(OmegaConf.structured(ExpertConfig(kind="delayed", delay=5)))["delay"]
        5
    """
    options = {name: cfg[name] for name in _OPTION_NAMES if name in cfg}
    if seed is not None:
        options["seed"] = seed
    return options
