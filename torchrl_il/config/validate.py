"""Checks of a whole run config: ranges and names before anything runs, and run folders' configs.

Each group's own rules sit with its schema (:mod:`torchrl_il.config.schemas`); this
module checks what spans groups, and what a config read back from a run folder may build.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from yaml import YAMLError

from torchrl_il.config.schemas import OFF_POLICY_ALGOS
from torchrl_il.instantiate import ConfigError, find_targets, resolve_target

__all__ = ["ALLOWED_TARGETS", "check_beta_schedule_target", "check_policy_target", "read_run_config", "validate"]

log = logging.getLogger(__name__)


def check_policy_target(cfg: DictConfig) -> None:
    """Refuses a config whose ``policy._target_`` is not one of the registered policy factories.

    Raises:
        ConfigError: in one line naming the target and the valid ones.
    """
    from torchrl_il.policies import POLICIES  # the stack loads when a config is checked, not composed

    target = OmegaConf.select(cfg, "policy._target_")
    try:
        factory = resolve_target(target)
    except ConfigError as err:
        raise ConfigError(f"policy.{err}") from None
    if factory not in POLICIES.values():
        raise ConfigError(f"policy._target_ {target!r} is not a policy factory; valid targets: "
                          + ", ".join(f"{f.__module__}.{f.__name__}" for f in POLICIES.values()))


#: The config ``_target_`` entries a config may hold: the policy's and DAgger's beta schedule.
ALLOWED_TARGETS = ("policy._target_", "algo.beta_schedule._target_")


def check_beta_schedule_target(cfg: DictConfig) -> None:
    """Refuses an ``algo.beta_schedule._target_`` that is not a beta schedule of the package.

    The target must be a :class:`~torchrl_il.collectors.BetaSchedule` subclass defined
    in :mod:`torchrl_il.collectors.schedules`; a config without the node passes.

    Raises:
        ConfigError: in one line naming the target and the valid ones.
    """
    from torchrl_il.collectors import schedules

    target = OmegaConf.select(cfg, "algo.beta_schedule._target_")
    if target is None and OmegaConf.select(cfg, "algo.beta_schedule") is None:
        return
    try:
        schedule = resolve_target(target)
    except ConfigError as err:
        raise ConfigError(f"algo.beta_schedule.{err}") from None
    valid = [obj for obj in vars(schedules).values()
             if isinstance(obj, type) and issubclass(obj, schedules.BetaSchedule) and obj is not schedules.BetaSchedule
             and obj.__module__ == schedules.__name__]
    if schedule not in valid:
        raise ConfigError(f"algo.beta_schedule._target_ {target!r} is not a beta schedule; valid targets: "
                          + ", ".join(f"{s.__module__}.{s.__name__}" for s in valid))


def read_run_config(run_dir: str | Path) -> DictConfig:
    """The config a run folder's ``.hydra/config.yaml`` holds, checked before anything is built from it.

    A run folder is something people pass to each other: its config may build only
    a registered policy and a beta schedule, and may hold no other ``_target_``.

    Args:
        run_dir: the run folder.

    Returns:
        The config, every interpolation resolvable.

    Raises:
        FileNotFoundError: the run folder has no ``.hydra/config.yaml``.
        ConfigError: the file is not a readable config, lacks ``env.name`` or
            ``policy``, or names a target that is refused; one line naming the file.
    """
    path = Path(run_dir) / ".hydra" / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: {run_dir} is not a run folder")
    try:
        cfg = OmegaConf.load(path)
        if isinstance(cfg, DictConfig):
            OmegaConf.to_container(cfg, resolve=True)
    except (OSError, UnicodeDecodeError, YAMLError, OmegaConfBaseException) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"{path} is not a readable run config: {first}") from None
    if not isinstance(cfg, DictConfig):
        raise ConfigError(f"{path} is not a readable run config: it holds no mapping")
    for key in ("env.name", "policy"):
        if OmegaConf.select(cfg, key) is None:
            raise ConfigError(f"{path} is not a run config: it has no {key}")
    stray = [where for where in find_targets(cfg) if where not in ALLOWED_TARGETS]
    if stray:
        raise ConfigError(f"{path}: the _target_ at {stray[0]} is refused; a run config builds only its policy "
                          "(policy._target_) and its beta schedule (algo.beta_schedule._target_)")
    try:
        check_policy_target(cfg)
        check_beta_schedule_target(cfg)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    return cfg


def _non_finite(node: Any, path: str = "") -> tuple[str, float] | None:
    if isinstance(node, dict):
        for key, value in node.items():
            hit = _non_finite(value, f"{path}.{key}" if path else str(key))
            if hit:
                return hit
    elif isinstance(node, list):
        for i, value in enumerate(node):
            hit = _non_finite(value, f"{path}[{i}]")
            if hit:
                return hit
    elif isinstance(node, float) and not math.isfinite(node):
        return path, node
    return None


def _memory_bytes() -> int:
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):  # no sysconf: no bound from memory
        return 0


def _check_batch_size(cfg: DictConfig) -> None:
    """A batch whose activations alone cannot fit in this machine's memory is refused before it is drawn."""
    batch = OmegaConf.select(cfg, "train.batch_size")
    if batch is None:
        return
    cells = OmegaConf.select(cfg, "policy.num_cells") or [256]
    # float32 activations and their gradients, per example, with room for the observation and action.
    per_example = 4 * 3 * (sum(int(c) for c in cells) + 128)
    memory = _memory_bytes()
    if memory and batch * per_example > memory:
        raise ConfigError(
            f"train.batch_size={batch} needs about {batch * per_example / 2**30:.0f} GiB for one batch's "
            f"activations, more than this machine's {memory / 2**30:.0f} GiB of memory; use a smaller "
            "train.batch_size"
        )


def _warn_untrained(cfg: DictConfig) -> None:
    algo = OmegaConf.select(cfg, "algo.name")
    rounds = OmegaConf.select(cfg, "algo.rounds", default=0) or 0
    if algo in OFF_POLICY_ALGOS:
        return
    if algo == "bc" and rounds == 0 and OmegaConf.select(cfg, "train.steps") == 0:
        log.warning("train.steps=0: the policy is not trained; it is evaluated and saved as initialized")
    elif rounds > 0 and OmegaConf.select(cfg, "algo.steps_per_round") == 0:
        log.warning("algo.steps_per_round=0: the policy is not trained in any round; it is evaluated and "
                    "saved as initialized")


#: The groups whose schema checks its own node, in the order they are checked.
GROUPS = ("env", "expert", "policy", "backbone", "loss", "algo", "logger", "data", "train", "eval")


def _check_groups(cfg: DictConfig) -> None:
    for group in GROUPS:
        node = cfg.get(group)
        if node is None:
            continue
        check = getattr(OmegaConf.get_type(cfg, group), "check", None)
        if check is not None:
            check(node)


def _check_across_groups(cfg: DictConfig) -> None:
    """The rules that tie two groups together: what a backbone or action chunks need of the algorithm and the loss."""
    backbone = OmegaConf.select(cfg, "backbone.name")
    if OmegaConf.select(cfg, "loss.action_dropout") and not OmegaConf.select(cfg, "backbone.previous_action"):
        raise ConfigError("loss.action_dropout needs backbone.previous_action=true")
    gate = OmegaConf.select(cfg, "algo.gate")
    if backbone not in (None, "mlp") and gate in ("ensemble", "ensemble_dagger"):
        raise ConfigError(f"backbone={backbone} is not available with algo.gate={gate}; use backbone=mlp")
    temporal = backbone in ("history", "lstm", "gru") or bool(OmegaConf.select(cfg, "backbone.previous_action"))
    if temporal and cfg.algo.name in ("hg_dagger", "hg_dagger_ensemble", "bc_corrective"):
        raise ConfigError(
            f"backbone={backbone} (history, recurrence or the previous action) needs whole episodes in the "
            f"dataset, and algo={cfg.algo.name} stores single labelled steps; use algo=bc, dagger or dart"
        )
    chunk = OmegaConf.select(cfg, "policy.chunk", default=1) or 1
    if chunk > 1 and gate in ("ensemble", "ensemble_dagger"):
        raise ConfigError(f"policy.chunk={chunk} is not available with algo.gate={gate} (an ensemble's members "
                          "do not carry a chunk from step to step); use policy.chunk=1")
    if chunk > 1 and cfg.algo.name == "bc_corrective":
        raise ConfigError(f"policy.chunk={chunk} needs the steps that follow each labelled state, and "
                          "algo=bc_corrective labels perturbed states that no trajectory continues; use "
                          "policy.chunk=1")
    if chunk > 1 and cfg.algo.name in OFF_POLICY_ALGOS:
        raise ConfigError(f"policy.chunk={chunk} is not available with algo={cfg.algo.name} (its actor is a one-step "
                          "Gaussian); use policy.chunk=1")
    if chunk > 1 and cfg.algo.name == "dagger" and (OmegaConf.select(cfg, "algo.workers") or 0) > 0:
        raise ConfigError(f"policy.chunk={chunk} with algo=dagger labels each state with the expert's own "
                          "rollout from a copy of its environment, made in the collecting process; use "
                          "algo.workers=0")
    if cfg.algo.name in OFF_POLICY_ALGOS and cfg.algo.frames_per_batch % cfg.env.num_envs:
        raise ConfigError(f"algo.frames_per_batch ({cfg.algo.frames_per_batch}) must be a multiple of "
                          f"env.num_envs ({cfg.env.num_envs})")


def _check_task_needs(cfg: DictConfig) -> None:
    """What needs dm-control's physics state is refused on a task without it (a TorchRL task)."""
    from torchrl_il.envs import get_task, list_tasks  # the registries load when a config is checked

    name = OmegaConf.select(cfg, "env.name")
    if name not in list_tasks() or get_task(name).has_physics:
        return
    algo = OmegaConf.select(cfg, "algo.name")
    if algo == "bc_corrective":
        raise ConfigError(f"algo=bc_corrective perturbs dm-control physics states, which env={name} (a TorchRL "
                          "task) has none of; use algo=bc, dagger or dart")
    chunk = OmegaConf.select(cfg, "policy.chunk", default=1) or 1
    if chunk > 1 and algo == "dagger":
        raise ConfigError(f"policy.chunk={chunk} with algo=dagger labels chunks from restored dm-control physics "
                          f"states, which env={name} (a TorchRL task) has none of; use policy.chunk=1 or algo=bc")


def validate(cfg: DictConfig) -> None:
    """Checks ranges and names before anything runs; raises :class:`ConfigError`.

    Every group's schema checks its own node (its ``check``); then come the rules
    across groups, what the task cannot give (dm-control physics states, on a TorchRL
    task), the ``_target_`` the config may build, and the batch's memory.
    """
    container = OmegaConf.to_container(cfg, resolve=False)
    hit = _non_finite(container)
    if hit:
        raise ConfigError(f"{hit[0]} must be a finite number, got {hit[1]}")
    _check_groups(cfg)
    _check_across_groups(cfg)
    _check_task_needs(cfg)
    # Hydra's own node (present when composed with it) configures Hydra, not the run.
    stray = [where for where in find_targets({k: v for k, v in container.items() if k != "hydra"})
             if where not in ALLOWED_TARGETS]
    if stray:
        raise ConfigError(f"{stray[0]} is refused: only policy._target_ and algo.beta_schedule._target_ name "
                          "a callable")
    check_policy_target(cfg)
    check_beta_schedule_target(cfg)
    _check_batch_size(cfg)
    _warn_untrained(cfg)
