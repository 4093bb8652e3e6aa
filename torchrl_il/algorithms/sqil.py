"""``algo=sqil``: soft Q imitation learning (Reddy et al., 2020) on a SAC learner.

No discriminator: the demonstrations go to SAC with reward 1, the learner's own
transitions with reward 0, and every batch is half of each (:func:`balanced_batch`).
The learner is drawn to the expert's states and actions, and away from where its
own actions lead elsewhere, without the environment's reward (only logged).
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.off_policy import ImitationSAC, run_off_policy
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.trainers import SACSettings

__all__ = ["SQILTrainer", "balanced_batch", "run_sqil"]

#: what SAC reads of a transition
SAC_KEYS = (keys.OBSERVATION, keys.ACTION, (keys.NEXT, keys.OBSERVATION), (keys.NEXT, keys.DONE),
            (keys.NEXT, keys.TERMINATED))


def balanced_batch(demonstrations: TensorDictBase, learner: TensorDictBase) -> TensorDict:
    """SQIL's batch: the demonstrations' transitions with reward 1, then the learner's with reward 0.

    Args:
        demonstrations: expert transitions (``"action"`` the expert's), as many as the batch's first part.
        learner: replay transitions, the batch's second part.

    Returns:
        The two, each reduced to what SAC reads, stacked with ``("next", "reward")`` set.
    """
    parts = []
    for part, reward in ((demonstrations, 1.0), (learner, 0.0)):
        part = part.select(*SAC_KEYS)
        part.set((keys.NEXT, keys.REWARD), torch.full((*part.batch_size, 1), reward))
        parts.append(part)
    return torch.cat(parts)


class SQILTrainer(ImitationSAC):
    """SAC on SQIL's constant rewards, from balanced batches of demonstrations and replay data.

    Args:
        task, settings, run_dir, logger, seed, evaluate, actor: as for
            :class:`~torchrl_il.trainers.SoftActorCritic`.
        demonstrations: the expert's transitions, with ``"observation"``,
            ``"expert_action"`` and ``("next", "observation")``.
        demo_fraction: the share of each batch drawn from the demonstrations (SQIL's: a half).
    """

    def __init__(self, task: str, settings: SACSettings, run_dir: str | Path, logger, *,
                 demonstrations: TensorDictBase, demo_fraction: float = 0.5, **kwargs) -> None:
        if (keys.NEXT, keys.OBSERVATION) not in demonstrations.keys(True):
            raise ValueError("algo=sqil needs the demonstrations' next observations (\"next\", \"observation\")")
        if not 0.0 < demo_fraction < 1.0:
            raise ValueError(f"algo.demo_fraction must be in (0, 1), got {demo_fraction}")
        if settings.batch_size < 2:
            raise ValueError(f"algo=sqil needs train.batch_size of at least 2 (half demonstrations, half "
                             f"the learner's), got {settings.batch_size}")
        super().__init__(task, settings, run_dir, logger, demonstrations=demonstrations, **kwargs)
        n = self.expert_labels
        # The tasks never terminate: a demonstration's last step is a truncation, not an end.
        no_end = torch.zeros(n, 1, dtype=torch.bool)
        self.demo_transitions = TensorDict({
            keys.OBSERVATION: self.expert_obs, keys.ACTION: self.expert_act,
            keys.NEXT: {keys.OBSERVATION: demonstrations.get((keys.NEXT, keys.OBSERVATION)).float(),
                        keys.DONE: no_end, keys.TERMINATED: no_end},
        }, [n])
        self.demo_batch_size = min(max(1, round(settings.batch_size * demo_fraction)), settings.batch_size - 1)

    def sample_batch(self):
        k = self.demo_batch_size
        demos = self.demo_transitions[torch.randint(self.expert_labels, (k,))]
        # Uniform over the buffer, as its sampler draws, in the batch's other part.
        learner = self.buffer[torch.randint(len(self.buffer), (self.settings.batch_size - k,))]
        return balanced_batch(demos, learner)


def run_sqil(ctx: RunContext) -> AlgorithmResult:
    """Demonstrations, then SAC on SQIL's rewards; resumes a run found in its directory."""
    return run_off_policy(ctx, SQILTrainer, {"demo_fraction": ctx.cfg.algo.demo_fraction}, settings=("demo_fraction",))
