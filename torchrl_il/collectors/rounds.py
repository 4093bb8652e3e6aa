"""One round of interactive imitation, as a labelling strategy sees it.

A :class:`LabellingStrategy` is how an algorithm gathers a round's labelled
transitions (the strategies themselves are in :mod:`torchrl_il.collectors.strategies`).
It is handed a :class:`RoundContext`, the few things a round's collection needs
(the round, its seeds, the learner, the expert, the task and the budget), and
returns a :class:`RoundData`. The loop that aggregates, trains and evaluates around
it is the algorithms' (:func:`torchrl_il.algorithms.run_interactive`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_il.collectors.mixture import MixturePolicy
from torchrl_il.collectors.rollouts import collect_rollouts
from torchrl_il.envs import EnvPool

__all__ = [
    "CORRECTIVE_STREAM",
    "LabellingStrategy",
    "MIXTURE_STREAM",
    "RoundContext",
    "RoundData",
    "TRAINER_STREAM",
    "WORKER_STREAM",
]

# A round's random streams are seeded at fixed offsets from the round's seed, each
# with a generator of its own, so that a resumed run redraws exactly what a
# killed one drew, whatever ran before in the process. The round's task seeds are
# the round's seed itself and up (one per episode).
#: The mixture's coin and DART's noise on the executed expert action.
MIXTURE_STREAM = 1
#: The policy copies of collection workers (worker ``w`` adds ``w``).
WORKER_STREAM = 2
#: The trainer's minibatch draws.
TRAINER_STREAM = 3
#: Corrective labels: the draws of demonstration steps and of their perturbations.
CORRECTIVE_STREAM = 4


@dataclass
class RoundData:
    """What one round gathered.

    Attributes:
        transitions: the labelled transitions to aggregate, with ``"source"`` and a
            per-round ``"episode"`` id (made unique across rounds by the loop).
        expert_queries: states on which the expert was asked for its action.
        env_steps: environment steps run.
        episodes: episodes run (labelled or not).
        takeovers: expert takeover segments (expert-gated DAgger).
        info: what else to record for the round (beta, noise level, ...).
    """

    transitions: TensorDictBase
    expert_queries: int
    env_steps: int
    episodes: int
    takeovers: int = 0
    info: dict = field(default_factory=dict)

    @property
    def labels(self) -> int:
        return int(self.transitions.shape[0])


@dataclass(frozen=True)
class RoundContext:
    """What a labelling strategy needs to gather round ``index``.

    Attributes:
        index: the round, from 0.
        seed: the round's seed: batch ``b`` of episodes runs on task seeds from
            :meth:`batch_seed`, and the round's random streams are seeded at fixed
            offsets from it (:data:`MIXTURE_STREAM`, ...).
        task: the registered task the episodes run on.
        expert: writes ``"expert_action"``.
        learner: the current learner (after training, in ``after_training``).
        action_spec: the task's action spec.
        labels: the round's budget of expert labels.
        episode_steps: steps per episode (episodes are cut there).
        episodes: episodes per batch, ``labels // episode_steps`` (at least 1).
        num_envs: environments stepped together in each process.
        workers: collection processes (0: this one).
        envs: the run's :class:`~torchrl_il.envs.EnvPool`; in one process the
            round's environments come from it (the same episodes, without
            rebuilding them every round). ``None`` builds them for the round.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> from torchrl_il.policies import make_policy
        >>> env = make_env("cartpole_swingup")
        >>> context = RoundContext(
        ...     index=0, seed=10, task="cartpole_swingup",
        ...     expert=make_expert("cartpole_swingup", action_spec=env.action_spec),
        ...     learner=make_policy("gaussian", env.observation_spec["observation"], env.action_spec),
        ...     action_spec=env.action_spec, labels=100, episode_steps=50, episodes=2, num_envs=2)
        >>> context.rollouts(context.mixture(beta=1.0)).shape
        torch.Size([100])
    """

    index: int
    seed: int
    task: str
    expert: TensorDictModuleBase
    learner: TensorDictModuleBase
    action_spec: TensorSpec
    labels: int
    episode_steps: int
    episodes: int
    num_envs: int = 16
    workers: int = 0
    envs: EnvPool | None = None

    def batch_seed(self, batch: int = 0) -> int:
        """The task seed of the first episode of batch ``batch`` (batches do not overlap)."""
        return self.seed + batch * self.episodes

    def mixture(self, **kwargs) -> MixturePolicy:
        """An expert/learner :class:`MixturePolicy` with the round's generator (``kwargs`` as its own)."""
        generator = torch.Generator().manual_seed(self.seed + MIXTURE_STREAM)
        return MixturePolicy(self.expert, self.learner, action_spec=self.action_spec, generator=generator,
                             **kwargs)

    def rollouts(self, policy: TensorDictModuleBase, batch: int = 0) -> TensorDictBase:
        """Batch ``batch`` of the round's episodes: :func:`collect_rollouts` of ``policy``."""
        seed = self.batch_seed(batch)
        env = self.task
        if self.envs is not None and self.workers == 0:
            # What collect_rollouts would build for the task name.
            env = self.envs.get(self.task, seed=seed, num_envs=min(self.num_envs, self.episodes),
                                max_episode_steps=self.episode_steps)
        with torch.no_grad():
            return collect_rollouts(
                env, policy, self.episodes, episode_steps=self.episode_steps, seed=seed,
                num_envs=self.num_envs, workers=self.workers, generator_seed=seed + WORKER_STREAM,
            )


class LabellingStrategy:
    """How an interactive algorithm gathers a round's labelled transitions.

    Subclasses implement :meth:`collect`; one that adapts between rounds (DART's
    noise) does so in :meth:`after_training` and keeps what it learnt in its state
    dict, which the run saves with each round.

    Attributes:
        ensemble_size: how many policy heads the learner needs (an ensemble above 1).
    """

    ensemble_size: int = 1

    def collect(self, context: RoundContext) -> RoundData:
        """Gathers round ``context.index``."""
        raise NotImplementedError

    def after_training(self, context: RoundContext, data: RoundData) -> None:
        """Called once the round's training is done; ``context.learner`` is the trained learner."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass
