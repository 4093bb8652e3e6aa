"""What an algorithm receives from the run: config, expert, logger, evaluation."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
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
        evaluate: ``evaluate(policy, final=False) -> eval fields`` on the first
            ``min(eval.round_episodes, eval.episodes)`` evaluation seeds, or with
            ``final=True`` (the run's final evaluation) on all ``eval.episodes``,
            normalized against the expert and random returns on the same seeds.
        envs: the run's batched environments, built once (:class:`~torchrl_il.envs.EnvPool`).
        evaluate_later: ``evaluate_later(policy, final=False)`` hands over the evaluation of the
            policy as it is now and returns at once: an object whose ``ready()`` says
            whether ``result()`` (the fields :attr:`evaluate` returns) is known, and
            whose ``result()`` waits for it. The run may evaluate it in a worker process
            beside what follows (:mod:`torchrl_il.evaluation.background`); ``None``
            evaluates at once (see :meth:`evaluate_soon`).
        on_last_round: called with the learner once the last round's evaluation is
            handed over: the run makes its final sampled evaluation then, while the
            worker evaluates the last rounds; ``None``: nothing.
    """

    cfg: DictConfig
    env: EnvBase
    expert: Expert
    logger: MetricLogger
    output_dir: Path
    evaluate: Callable[..., dict]
    envs: EnvPool = field(default_factory=EnvPool)
    evaluate_later: Callable[..., Any] | None = None
    on_last_round: Callable[..., None] | None = None

    def evaluate_soon(self, policy, *, final: bool = False) -> Any:
        """:attr:`evaluate_later` where the run has one; else the evaluation done now, in the same form.

        ``final``: the run's final evaluation (``eval.episodes`` episodes), not one along the run.
        """
        if self.evaluate_later is not None:
            return self.evaluate_later(policy, final=final)
        return _Done(self.evaluate(policy, final=final))


class _Done:
    """An evaluation already made."""

    def __init__(self, fields: dict) -> None:
        self._fields = fields

    def ready(self) -> bool:
        return True

    def result(self) -> dict:
        return self._fields
