"""Metric logging: one helper for every metric, and a reader for offline wandb runs."""

from torchrl_il.loggers.metric_logger import LOGGER_KINDS, MetricLogger, make_logger
from torchrl_il.loggers.wandb_reader import (
    WandbRunInfo,
    read_wandb_run,
    read_wandb_run_info,
    wait_for_wandb_run,
)

__all__ = [
    "LOGGER_KINDS",
    "MetricLogger",
    "WandbRunInfo",
    "make_logger",
    "read_wandb_run",
    "read_wandb_run_info",
    "wait_for_wandb_run",
]
