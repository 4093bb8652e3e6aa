"""The one place where config nodes become objects, and where configs are checked.

A ``_target_`` can name only a public callable defined inside the ``torchrl_il``
package: the dotted name is checked before anything is imported, and resolved one
attribute at a time, so that neither ``os.system`` nor a name re-exported into one
of the package's modules (``torchrl_il.io.os.system``) is ever reached. Configs read
back from a run folder go through the same check.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import logging
import math
import os
from pathlib import Path
from types import ModuleType
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = ["ConfigError", "check_beta_schedule_target", "check_policy_target", "find_targets", "instantiate",
           "read_run_config", "resolve_target", "validate"]

log = logging.getLogger(__name__)

PACKAGE = "torchrl_il"


class ConfigError(ValueError):
    """A config value is out of range or names something that does not exist."""


def _refuse(target: Any, why: str) -> ConfigError:
    return ConfigError(f"_target_ {target!r} is refused: {why}; only public callables defined in the "
                       f"{PACKAGE} package can be built")


def _defined_in_package(obj: Any) -> bool:
    if isinstance(obj, ModuleType):
        name = obj.__name__
    else:
        name = getattr(obj, "__module__", None)
    return isinstance(name, str) and (name == PACKAGE or name.startswith(PACKAGE + "."))


def resolve_target(target: Any) -> Any:
    """The callable a ``_target_`` names, if it is a public one defined in ``torchrl_il``.

    The name is checked before anything is imported (``torchrl_il.`` first, no part
    starting with an underscore), then resolved one attribute at a time from the
    package: every step must be a module of the package or an object whose
    ``__module__`` is one, so a name re-exported from elsewhere is refused.

    Args:
        target: the dotted name, as a ``_target_`` holds it.

    Returns:
        The callable.

    Raises:
        ConfigError: anything else, in one line naming the target.

    Example:
        >>> resolve_target("torchrl_il.policies.make_gaussian_policy").__name__
        'make_gaussian_policy'
    """
    if not isinstance(target, str) or not target:
        raise _refuse(target, "it is not a dotted name")
    parts = target.split(".")
    if parts[0] != PACKAGE:
        raise _refuse(target, f"it is outside the {PACKAGE} package")
    if len(parts) < 2:
        raise _refuse(target, "it is not a callable")
    bad = [p for p in parts if not p.isidentifier() or p.startswith("_")]
    if bad:
        raise _refuse(target, f"{bad[0]!r} is not a public name")
    obj: Any = importlib.import_module(PACKAGE)
    for i, part in enumerate(parts[1:], start=2):
        prefix = ".".join(parts[:i])
        if isinstance(obj, ModuleType) and not hasattr(obj, part) and hasattr(obj, "__path__"):
            # A submodule of a package of ours that nothing has imported yet.
            if importlib.util.find_spec(prefix) is not None:
                importlib.import_module(prefix)
        child = obj.__dict__.get(part) if isinstance(obj, ModuleType) else getattr(obj, part, None)
        if child is None:
            raise _refuse(target, f"{prefix} does not exist")
        if not _defined_in_package(child):
            raise _refuse(target, f"{prefix} is not defined in {PACKAGE}")
        obj = child
    if isinstance(obj, ModuleType) or not callable(obj):
        raise _refuse(target, "it is not a callable")
    return obj


def find_targets(node: Any, path: str = "") -> list[str]:
    """The dotted keys of every ``_target_`` anywhere inside a config node, sorted."""
    if isinstance(node, (DictConfig, ListConfig)):
        node = OmegaConf.to_container(node, resolve=False)
    found = []
    if isinstance(node, dict):
        for key, value in node.items():
            where = f"{path}.{key}" if path else str(key)
            if key == "_target_":
                found.append(where)
            found += find_targets(value, where)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found += find_targets(value, f"{path}[{i}]")
    return sorted(found)


def check_policy_target(cfg: DictConfig) -> None:
    """Refuses a config whose ``policy._target_`` is not one of the registered policy factories.

    Raises:
        ConfigError: in one line naming the target and the valid ones.
    """
    from torchrl_il.policies import POLICIES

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
    from omegaconf.errors import OmegaConfBaseException
    from yaml import YAMLError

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
    if algo == "gail":
        return
    if algo == "bc" and rounds == 0 and OmegaConf.select(cfg, "train.steps") == 0:
        log.warning("train.steps=0: the policy is not trained; it is evaluated and saved as initialized")
    elif rounds > 0 and OmegaConf.select(cfg, "algo.steps_per_round") == 0:
        log.warning("algo.steps_per_round=0: the policy is not trained in any round; it is evaluated and "
                    "saved as initialized")


# (dotted key, lowest allowed value) for every count in the config.
_MINIMA = {
    "data.num_demos": 1,
    "data.val_episodes": 0,
    "train.steps": 0,
    "train.batch_size": 1,
    "train.val_every": 0,
    "train.eval_every": 0,
    "train.threads": 0,
    "train.grad_clip": 0,
    "eval.episodes": 1,
    "env.num_envs": 1,
    "algo.rounds": 0,
    "algo.labels_per_round": 1,
    "algo.episode_steps": 1,
    "algo.steps_per_round": 0,
    "algo.workers": 0,
    "algo.beta_schedule.rounds_to_zero": 0,
    "algo.hold": 0,
    "algo.ensemble_size": 1,
    "algo.max_steps_factor": 1,
    "backbone.length": 1,
    "backbone.hidden_size": 1,
    "backbone.num_layers": 1,
    "backbone.sequence_length": 1,
    "algo.noise_std": 0,
    "algo.noise_gain": 0,
    "algo.position_scale": 0,
    "algo.velocity_scale": 0,
}

# (dotted key, valid choices) of the algorithm options that name a variant.
_ALGO_CHOICES = {
    "algo.mix_mode": ("step", "episode"),
    "algo.noise_fit": ("learner_error", "fixed"),
    "algo.gate": ("expert", "ensemble"),
    "backbone.observation": ("full", "no_velocity"),
    "backbone.angles": ("raw", "sincos"),
    "backbone.slice_from": ("random", "episode_start"),
}


def validate(cfg: DictConfig) -> None:
    """Checks ranges and names before anything runs; raises :class:`ConfigError`."""
    from torchrl_il.algorithms import ALGORITHMS
    from torchrl_il.envs import list_tasks
    from torchrl_il.experts import EXPERT_KINDS
    from torchrl_il.loggers import LOGGER_KINDS
    from torchrl_il.policies import POLICIES
    from torchrl_il.policies.backbones import BACKBONES

    container = OmegaConf.to_container(cfg, resolve=False)
    hit = _non_finite(container)
    if hit:
        raise ConfigError(f"{hit[0]} must be a finite number, got {hit[1]}")
    for key, lowest in _MINIMA.items():
        value = OmegaConf.select(cfg, key)
        if value is not None and value < lowest:
            raise ConfigError(f"{key} must be at least {lowest}, got {value}")
    if not 0 < cfg.train.lr:
        raise ConfigError(f"train.lr must be positive, got {cfg.train.lr}")
    if not 0 <= cfg.eval.tolerance <= 1:
        raise ConfigError(f"eval.tolerance must be in [0, 1], got {cfg.eval.tolerance}")
    delay = OmegaConf.select(cfg, "expert.delay")
    if delay is not None and (isinstance(delay, bool) or not isinstance(delay, int) or delay < 0):
        raise ConfigError(f"expert.delay must be an integer of at least 0, got {delay}")
    noise_std = OmegaConf.select(cfg, "expert.noise_std")
    if noise_std is not None and not noise_std >= 0:
        raise ConfigError(f"expert.noise_std must be at least 0, got {noise_std}")
    smoothing = OmegaConf.select(cfg, "expert.smoothing")
    if smoothing is not None and not 0 <= smoothing < 1:
        raise ConfigError(f"expert.smoothing must be in [0, 1), got {smoothing}")
    for key, valid in _ALGO_CHOICES.items():
        value = OmegaConf.select(cfg, key)
        if value is not None and value not in valid:
            raise ConfigError(f"unknown {key} {value!r}; valid choices: {', '.join(valid)}")
    dropout = OmegaConf.select(cfg, "backbone.action_dropout")
    if dropout is not None and not 0 <= dropout < 1:
        raise ConfigError(f"backbone.action_dropout must be in [0, 1), got {dropout}")
    if dropout and not cfg.backbone.previous_action:
        raise ConfigError("backbone.action_dropout needs backbone.previous_action=true")
    backbone = OmegaConf.select(cfg, "backbone.name")
    if backbone not in (None, "mlp") and OmegaConf.select(cfg, "algo.gate") == "ensemble":
        raise ConfigError(f"backbone={backbone} is not available with algo.gate=ensemble; use backbone=mlp")
    temporal = backbone in ("history", "lstm", "gru") or bool(OmegaConf.select(cfg, "backbone.previous_action"))
    if temporal and cfg.algo.name in ("hg_dagger", "hg_dagger_ensemble", "bc_corrective"):
        raise ConfigError(
            f"backbone={backbone} (history, recurrence or the previous action) needs whole episodes in the "
            f"dataset, and algo={cfg.algo.name} stores single labelled steps; use algo=bc, dagger or dart"
        )
    for key in ("algo.beta_schedule.beta", "algo.beta_schedule.beta0", "algo.beta_schedule.p",
                "algo.corrective_fraction"):
        value = OmegaConf.select(cfg, key)
        if value is not None and not 0 <= value <= 1:
            raise ConfigError(f"{key} must be in [0, 1], got {value}")
    if cfg.algo.name == "gail":
        for key in ("algo.env_steps", "algo.frames_per_batch", "algo.disc_every", "algo.eval_every"):
            if OmegaConf.select(cfg, key) < 1:
                raise ConfigError(f"{key} must be at least 1, got {OmegaConf.select(cfg, key)}")
        for key in ("algo.init_random_steps", "algo.bc_steps", "algo.grad_penalty", "algo.checkpoint_every"):
            if OmegaConf.select(cfg, key) < 0:
                raise ConfigError(f"{key} must be at least 0, got {OmegaConf.select(cfg, key)}")
        if cfg.algo.frames_per_batch % cfg.env.num_envs:
            raise ConfigError(f"algo.frames_per_batch ({cfg.algo.frames_per_batch}) must be a multiple of "
                              f"env.num_envs ({cfg.env.num_envs})")
    elif cfg.algo.name != "bc" and cfg.algo.rounds < 1:
        raise ConfigError(f"algo.rounds must be at least 1 for algo={cfg.algo.name}, got {cfg.algo.rounds}")
    if cfg.algo.name == "hg_dagger_ensemble" and cfg.algo.gate != "ensemble":
        raise ConfigError("algo=hg_dagger_ensemble needs algo.gate=ensemble")
    if OmegaConf.select(cfg, "algo.gate") == "ensemble" and cfg.algo.ensemble_size < 2:
        raise ConfigError(f"algo.gate=ensemble needs algo.ensemble_size of at least 2, got {cfg.algo.ensemble_size}")
    for key, value, valid in (
        ("env.name", cfg.env.name, list_tasks()),
        ("expert.kind", cfg.expert.kind, EXPERT_KINDS),
        ("policy.name", cfg.policy.name, list(POLICIES)),
        *([("backbone.name", backbone, BACKBONES)] if backbone is not None else []),
        ("algo.name", cfg.algo.name, list(ALGORITHMS)),
        ("logger.kind", cfg.logger.kind, LOGGER_KINDS),
        ("logger.mode", cfg.logger.mode, ("offline", "online", "disabled")),
        ("train.matmul_precision", cfg.train.matmul_precision, ("float32", "bfloat16")),
    ):
        if value not in valid:
            raise ConfigError(f"unknown {key} {value!r}; valid choices: {', '.join(valid)}")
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


def instantiate(node: DictConfig, /, **kwargs: Any) -> Any:
    """Builds the object a node's ``_target_`` names, with ``kwargs`` added.

    Fields that describe the node rather than the object (``name``) are dropped.
    ``kwargs`` are passed as they are (specs and modules are no config values).
    The target must be a public callable defined in ``torchrl_il``
    (:func:`resolve_target`), and no option may hold a ``_target_`` of its own.

    Raises:
        ConfigError: in one line naming the target, for a refused target, a nested
            ``_target_``, or options the target does not take.
    """
    options = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)
    options.pop("name", None)
    target_name = options.pop("_target_", None)
    nested = find_targets(options)
    if nested:
        raise _refuse(target_name, f"its options hold a _target_ of their own ({nested[0]})")
    target = resolve_target(target_name)
    try:
        inspect.signature(target).bind(**options, **kwargs)
    except TypeError as err:
        raise ConfigError(f"_target_ {target_name!r} cannot take these options: {err}") from None
    except ValueError:  # no signature to check against (a builtin): let the call tell
        pass
    return target(**options, **kwargs)
