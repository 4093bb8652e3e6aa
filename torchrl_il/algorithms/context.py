"""What an algorithm receives from the run: config, expert, logger, evaluation."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig
from torchrl.envs import EnvBase

from torchrl_il.envs import EnvPool
from torchrl_il.experts import Expert
from torchrl_il.loggers import MetricLogger

__all__ = ["RunContext"]


@dataclass
class RunContext:
    """The pieces every algorithm uses.

    Attributes:
        cfg: the validated config.
        env: one environment of the task, for its specs (built once per run).
        expert: the task's expert, writing ``"expert_action"``.
        logger: the run's metric logger.
        output_dir: the run directory (checkpoints go here).
        evaluate: ``evaluate(policy) -> eval fields`` on the run's evaluation seeds,
            normalized against the expert and random returns on the same seeds.
        envs: the run's batched environments, built once (:class:`~torchrl_il.envs.EnvPool`).
    """

    cfg: DictConfig
    env: EnvBase
    expert: Expert
    logger: MetricLogger
    output_dir: Path
    evaluate: Callable[..., dict]
    envs: EnvPool = field(default_factory=EnvPool)
