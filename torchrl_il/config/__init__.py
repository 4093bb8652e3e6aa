"""Configuration: typed Hydra schemas, validation, and instantiation."""

from torchrl_il.config.instantiate import ConfigError, instantiate, validate
from torchrl_il.config.schemas import (
    AlgoConfig,
    CollectConfig,
    Config,
    DataConfig,
    DeterministicPolicyConfig,
    EnvConfig,
    EvalConfig,
    ExpertConfig,
    GaussianPolicyConfig,
    LoggerConfig,
    PolicyConfig,
    TrainConfig,
    register_collect_config,
    register_train_expert_config,
    TrainExpertConfig,
    register_configs,
)

__all__ = [
    "AlgoConfig",
    "Config",
    "ConfigError",
    "DataConfig",
    "DeterministicPolicyConfig",
    "EnvConfig",
    "EvalConfig",
    "ExpertConfig",
    "GaussianPolicyConfig",
    "LoggerConfig",
    "PolicyConfig",
    "TrainConfig",
    "instantiate",
    "CollectConfig",
    "register_collect_config",
    "register_train_expert_config",
    "TrainExpertConfig",
    "register_configs",
    "validate",
]
