"""Typed schemas of the Hydra config, registered in the ``ConfigStore``.

The YAML files under ``conf/`` only select and override; every key and type is
declared here, so a misspelt key or a wrong type is refused before anything runs.
Nodes that build an object carry ``_target_``, the callable they are instantiated
with (see :func:`torchrl_il.config.instantiate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

__all__ = [
    "AlgoConfig",
    "Config",
    "DataConfig",
    "DeterministicPolicyConfig",
    "EnvConfig",
    "EvalConfig",
    "ExpertConfig",
    "GaussianPolicyConfig",
    "LoggerConfig",
    "PolicyConfig",
    "TrainConfig",
    "CollectConfig",
    "register_collect_config",
    "register_configs",
]


@dataclass
class EnvConfig:
    """The task: a registered task name, and how many environments collect at once."""

    name: str = MISSING
    num_envs: int = 16


@dataclass
class ExpertConfig:
    """The expert: ``scripted`` is a hand-designed controller of the task."""

    kind: str = "scripted"


@dataclass
class PolicyConfig:
    """A policy head over an MLP; ``_target_`` is its factory."""

    _target_: str = MISSING
    name: str = MISSING
    num_cells: list[int] = field(default_factory=lambda: [256, 256])
    activation: str = "relu"


@dataclass
class GaussianPolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.make_gaussian_policy"
    name: str = "gaussian"
    scale_lb: float = 1e-4


@dataclass
class DeterministicPolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.make_deterministic_policy"
    name: str = "deterministic"


@dataclass
class AlgoConfig:
    """The algorithm; ``label_margin`` shrinks labels inside the action bounds."""

    name: str = "bc"
    label_margin: float = 1e-3


@dataclass
class LoggerConfig:
    """``wandb`` (offline unless ``mode=online``), ``csv`` or ``none``."""

    kind: str = "wandb"
    mode: str = "offline"
    project: str = "torchrl_il"


@dataclass
class DataConfig:
    """Demonstrations: collected on the fly, or read from ``path``."""

    num_demos: int = 10
    val_episodes: int = 2
    path: str | None = None
    seed: int = 100_000


@dataclass
class TrainConfig:
    steps: int = 3000
    batch_size: int = 256
    lr: float = 1e-3
    val_every: int = 500
    eval_every: int = 0
    compile: bool = False
    matmul_precision: str = "float32"
    progress: bool = True


@dataclass
class EvalConfig:
    """Evaluation seeds ``seed .. seed + episodes - 1``; disagreement tolerance."""

    episodes: int = 10
    seed: int = 0
    tolerance: float = 0.1


@dataclass
class Config:
    env: EnvConfig = MISSING
    expert: ExpertConfig = MISSING
    policy: PolicyConfig = MISSING
    algo: AlgoConfig = MISSING
    logger: LoggerConfig = MISSING
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    seed: int = 0


def register_configs() -> None:
    """Stores the schemas; YAML group files extend them through their ``defaults``."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    cs.store(group="env", name="base_env", node=EnvConfig)
    cs.store(group="expert", name="base_expert", node=ExpertConfig)
    cs.store(group="policy", name="base_gaussian", node=GaussianPolicyConfig)
    cs.store(group="policy", name="base_deterministic", node=DeterministicPolicyConfig)
    cs.store(group="algo", name="base_algo", node=AlgoConfig)
    cs.store(group="logger", name="base_logger", node=LoggerConfig)


@dataclass
class CollectConfig:
    """``scripts/collect_demos.py``: expert episodes of a task written to ``out``."""

    env: EnvConfig = MISSING
    expert: ExpertConfig = MISSING
    episodes: int = 25
    seed: int = 100_000
    out: str = MISSING


def register_collect_config() -> None:
    register_configs()
    ConfigStore.instance().store(name="base_collect", node=CollectConfig)
