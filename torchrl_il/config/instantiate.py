"""The one place where config nodes become objects, and where configs are checked."""

from __future__ import annotations

from typing import Any

import hydra.utils
from omegaconf import DictConfig, OmegaConf

__all__ = ["ConfigError", "instantiate", "validate"]


class ConfigError(ValueError):
    """A config value is out of range or names something that does not exist."""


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
    "algo.rounds_to_zero": 0,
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
    "algo.beta_schedule": ("constant", "linear", "exponential", "first_round"),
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
    for key in ("algo.beta0", "algo.p", "algo.corrective_fraction"):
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


def instantiate(node: DictConfig, /, **kwargs: Any) -> Any:
    """Builds the object a node's ``_target_`` names, with ``kwargs`` added.

    Fields that describe the node rather than the object (``name``) are dropped.
    ``kwargs`` are passed as they are (specs and modules are no config values).
    """
    options = OmegaConf.to_container(node, resolve=True)
    options.pop("name", None)
    target = hydra.utils.get_method(options.pop("_target_"))
    return target(**options, **kwargs)
