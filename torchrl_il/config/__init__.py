"""Configuration: typed Hydra schemas, validation, and instantiation."""

from torchrl_il.config.validate import check_beta_schedule_target, check_policy_target, read_run_config, validate
from torchrl_il.instantiate import ConfigError, instantiate, resolve_target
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

__all__ = ["AlgoConfig", "check_beta_schedule_target", "check_policy_target", "CollectConfig", "Config", "ConfigError", "DataConfig",
           "DeterministicPolicyConfig", "EnvConfig", "EvalConfig", "ExpertConfig", "GaussianPolicyConfig",
           "instantiate", "LoggerConfig", "PolicyConfig", "read_run_config", "register_collect_config",
           "register_configs", "register_train_expert_config", "resolve_target", "TrainConfig",
           "TrainExpertConfig", "validate"]
