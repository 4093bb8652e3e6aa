"""``algo=bc_corrective``: BC with corrective labels on perturbed physics states.

The simulator counterpart of the side cameras of end-to-end driving (Bojarski et
al., 2016) and forest-trail drones (Giusti et al., 2016): each round's expert
demonstrations are accompanied by expert labels on states near them whose joint
positions and velocities were perturbed, so the learner sees how to recover
without ever being run.
"""

from __future__ import annotations

import torch

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import InteractiveRun, RoundCollector, RoundData, run_interactive
from torchrl_il.data import collect_corrective

__all__ = ["CorrectiveCollector", "run_bc_corrective"]

_KEPT = (keys.OBSERVATION, keys.EXPERT_ACTION, keys.EPISODE, keys.SOURCE)


class CorrectiveCollector(RoundCollector):
    """Demonstrations plus ``fraction`` of the round's labels on perturbed states.

    Args:
        fraction: the share of a round's labels that are corrective.
        position_scale: standard deviation of the joint position perturbation.
        velocity_scale: standard deviation of the joint velocity perturbation.
    """

    def __init__(self, *, fraction: float = 0.5, position_scale: float = 0.1, velocity_scale: float = 0.5) -> None:
        if not 0 <= fraction < 1:
            raise ValueError(f"corrective_fraction must be in [0, 1), got {fraction}")
        self.fraction = fraction
        self.position_scale = position_scale
        self.velocity_scale = velocity_scale

    def collect(self, run: InteractiveRun, round_index: int) -> RoundData:
        total = run.algo.labels_per_round
        steps = run.episode_steps
        episodes = max(1, round((1 - self.fraction) * total / steps))
        demos, corrective = collect_corrective(
            run.task, run.ctx.expert, episodes, seed=run.seed(round_index), episode_steps=steps,
            num_labels=max(0, total - episodes * steps), position_scale=self.position_scale,
            velocity_scale=self.velocity_scale, generator_seed=run.seed(round_index) + 4,
            num_envs=run.cfg.env.num_envs,
        )
        data = torch.cat([demos.select(*_KEPT), corrective.select(*_KEPT)])
        return RoundData(data, expert_queries=data.shape[0], env_steps=demos.shape[0], episodes=episodes,
                         info={"corrective_labels": corrective.shape[0]})


def run_bc_corrective(ctx: RunContext) -> dict:
    """Corrective BC over ``algo.rounds`` rounds."""
    algo = ctx.cfg.algo
    return run_interactive(ctx, CorrectiveCollector(fraction=algo.corrective_fraction,
                                                    position_scale=algo.position_scale,
                                                    velocity_scale=algo.velocity_scale))
