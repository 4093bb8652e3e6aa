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
from torchrl.envs import EnvBase

from torchrl_il import keys
from torchrl_il.collectors.chunk_labels import ChunkLabeller
from torchrl_il.collectors.mixture import MixturePolicy, add_primers
from torchrl_il.collectors.rollouts import collect_rollouts
from torchrl_il.envs import EnvPool, make_env
from torchrl_il.policies.seeding import reseed

__all__ = [
    "CHUNK_LABEL_STREAM",
    "CORRECTIVE_STREAM",
    "HELD_OUT_SEED",
    "HELD_OUT_STREAM",
    "LEARNER_STREAM",
    "LabellingStrategy",
    "MIXTURE_STREAM",
    "RoundContext",
    "RoundData",
    "ENVIRONMENT_STREAM",
    "TRAINER_STREAM",
]

# A round's random streams are seeded at fixed offsets from the round's seed, each
# with a generator of its own, so that a resumed run redraws exactly what a
# killed one drew, whatever ran before in the process. The round's task seeds are
# the round's seed itself and up (one per episode).
#: The mixture's coin and DART's noise on the executed expert action.
MIXTURE_STREAM = 1
#: The mixture's per-environment generators in a batch of episodes: environment ``g``
#: draws from one keyed on (the batch's first task seed plus this, ``g``), in this
#: process or in the collection worker that steps it.
ENVIRONMENT_STREAM = 2
#: The trainer's minibatch draws.
TRAINER_STREAM = 3
#: Corrective labels: the draws of demonstration steps and of their perturbations.
CORRECTIVE_STREAM = 4
#: The noise of held-out episodes (DART's error estimate).
HELD_OUT_STREAM = 5
#: Held-out episodes of a round run on task seeds from the round's seed plus this, far
#: from its batches (a round's seeds span 10000).
HELD_OUT_SEED = 5000
#: The learner's own generators (the diffusion head's held noise), restarted for each
#: batch of episodes from the batch's first task seed plus this.
LEARNER_STREAM = 6
#: The generators of the expert that rolls out chunk labels (a noisy expert's), restarted
#: for each batch of episodes from the batch's first task seed plus this.
CHUNK_LABEL_STREAM = 7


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
        num_envs: environments stepped together (in all collection processes).
        workers: collection processes (0: this one).
        collector: with ``workers``, the TorchRL collector they run under
            (:data:`~torchrl_il.collectors.COLLECTORS`).
        envs: the run's :class:`~torchrl_il.envs.EnvPool`; in one process the
            round's environments come from it (the same episodes, without
            rebuilding them every round). ``None`` builds them for the round.
        last: whether this is the run's last round (nothing after it needs what
            ``after_training`` learns).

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
    collector: str = "multi_sync"
    envs: EnvPool | None = None
    last: bool = False

    def batch_seed(self, batch: int = 0) -> int:
        """The task seed of the first episode of batch ``batch`` (batches do not overlap)."""
        return self.seed + batch * self.episodes

    def mixture(self, **kwargs) -> MixturePolicy:
        """An expert/learner :class:`MixturePolicy` with the round's generator (``kwargs`` as its own)."""
        generator = torch.Generator().manual_seed(self.seed + MIXTURE_STREAM)
        return MixturePolicy(self.expert, self.learner, action_spec=self.action_spec, generator=generator,
                             **kwargs)

    def rollouts(self, policy: TensorDictModuleBase, batch: int = 0, *,
                 labeller: ChunkLabeller | None = None) -> TensorDictBase:
        """Batch ``batch`` of the round's episodes: :func:`collect_rollouts` of ``policy``.

        The generators the policy keeps of its own (a diffusion learner's held noise)
        restart from the batch's seed (:data:`LEARNER_STREAM`), so a resumed round draws
        what the killed one drew. A mixture draws each environment's coins and noise from
        a generator of its own (:data:`ENVIRONMENT_STREAM`), so the batch is the same in
        this process and over any number of workers. With a ``labeller``, each visited state also gets the
        expert's own chunk of labels from it (:class:`ChunkLabeller`), in this process
        only, where the environments' physics can be copied.

        Raises:
            ValueError: a ``labeller`` with collection workers.
        """
        seed = self.batch_seed(batch)
        reseed(policy, seed + LEARNER_STREAM)
        if labeller is not None:
            if self.workers != 0:
                raise ValueError(f"chunk labels are made in the collecting process; set algo.workers=0 "
                                 f"(got {self.workers}) with policy.chunk={labeller.chunk}")
            labeller.reseed(seed + CHUNK_LABEL_STREAM)
            num_envs = min(self.num_envs, self.episodes)
            env = self._env(seed, num_envs)
            built = isinstance(env, str)
            if built:
                env = make_env(self.task, seed=seed, num_envs=num_envs, max_episode_steps=self.episode_steps)
            try:
                with torch.no_grad():
                    return collect_rollouts(env, labeller.labelling(policy, env), self.episodes,
                                            episode_steps=self.episode_steps, seed=seed, num_envs=self.num_envs)
            finally:
                if built:
                    env.close()
        env = self._env(seed, min(self.num_envs, self.episodes)) if self.workers == 0 else self.task
        with torch.no_grad():
            return collect_rollouts(
                env, policy, self.episodes, episode_steps=self.episode_steps, seed=seed,
                num_envs=self.num_envs, workers=self.workers, generator_seed=seed + ENVIRONMENT_STREAM,
                collector=self.collector,
            )

    def held_out(self, policy: TensorDictModuleBase, episodes: int) -> TensorDictBase:
        """``episodes`` episodes of ``policy`` on the round's held-out task seeds, in this process.

        They run on task seeds ``seed + HELD_OUT_SEED`` and up, which no batch of any
        round uses, so they can measure a learner on states it was not trained on.
        """
        seed = self.seed + HELD_OUT_SEED
        reseed(policy, seed + LEARNER_STREAM)
        with torch.no_grad():
            return collect_rollouts(self._env(seed, min(self.num_envs, episodes)), policy, episodes,
                                    episode_steps=self.episode_steps, seed=seed, num_envs=self.num_envs)

    def _env(self, seed: int, num_envs: int):
        """The pool's batch of ``num_envs`` environments from task seed ``seed`` (what
        :func:`collect_rollouts` would build for the task name), or the name without a pool."""
        if self.envs is None:
            return self.task
        return self.envs.get(self.task, seed=seed, num_envs=num_envs, max_episode_steps=self.episode_steps)

    def side_by_side(self, policy: MixturePolicy) -> int:
        """How many consecutive batches :meth:`rollout_batches` may step at once (1: one at a time).

        Batches run side by side give exactly what they give one at a time when each
        batch fits in one environment per episode, the policy draws no random numbers
        (whose order would depend on the batch width) and the collection is in this
        process: then every episode sees only its own task seed, its own physics and
        its own row of the policy.
        """
        if self.workers != 0 or policy.draws_random or self.episodes * 2 > self.num_envs:
            return 1
        return self.num_envs // self.episodes

    def rollout_batches(self, policy: MixturePolicy, first: int, count: int) -> list[TensorDictBase]:
        """Batches ``first .. first + count - 1``, each as :meth:`rollouts` gives it.

        With ``count`` up to :meth:`side_by_side`, the batches' episodes are stepped
        together in one environment of ``count * episodes`` (fewer steps of the policy
        and of the environment's bookkeeping for the same work); otherwise they are
        collected one after another.
        """
        if count < 1:
            raise ValueError(f"count must be at least 1, got {count}")
        if count == 1 or count > self.side_by_side(policy):
            return [self.rollouts(policy, batch) for batch in range(first, first + count)]
        episodes = count * self.episodes
        seed = self.batch_seed(first)
        env = self._env(seed, episodes)
        with torch.no_grad():
            # Without a pool there is no environment to try the policy on before collecting.
            alone = not isinstance(env, str) and acts_block_by_block(policy, env, self.episodes)
            data = collect_rollouts(env, policy if alone else _Chunked(policy, self.episodes), episodes,
                                    episode_steps=self.episode_steps, seed=seed, num_envs=episodes)
        # One episode per environment, environment j on task seed seed + j: batch
        # first + b holds environments b * episodes .. (b + 1) * episodes - 1.
        episode = data.get(keys.EPISODE)
        batches = []
        for b in range(count):
            part = data[(episode >= b * self.episodes) & (episode < (b + 1) * self.episodes)]
            part.set(keys.EPISODE, part.get(keys.EPISODE) - b * self.episodes)
            batches.append(part)
        return batches


class _Chunked(TensorDictModuleBase):
    """Calls ``policy`` on each block of ``rows`` environments apart and writes the results back.

    Matrix products are not always bitwise the same row by row for a different number
    of rows (BLAS picks its kernels by shape), so batches stepped side by side act on
    blocks of exactly the rows each would have alone.
    """

    def __init__(self, policy: TensorDictModuleBase, rows: int) -> None:
        super().__init__()
        self.policy = policy
        self.rows = rows
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)

    def make_primer(self):
        return self.policy.make_primer()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = tensordict.shape[0]
        blocks = [self.policy(tensordict[i:i + self.rows].clone()) for i in range(0, n, self.rows)]
        for key in self.out_keys:
            parts = [block.get(key, None) for block in blocks]
            if all(part is None for part in parts):
                continue  # declared, written by no block (a learner's loc and scale on its direct path)
            if any(part is None for part in parts):
                raise RuntimeError(f"the policy wrote {key!r} for some blocks of environments and not for others")
            tensordict.set(key, torch.cat(parts))
        return tensordict


def acts_block_by_block(policy: TensorDictModuleBase, env: EnvBase, rows: int) -> bool:
    """Whether ``policy`` gives each block of ``rows`` of ``env``'s environments what it gives them alone.

    BLAS picks its matrix-product kernels by shape, and with them the rounding: on
    some machines and sizes a row's result changes with the number of rows beside
    it. Kernels are chosen by shape, not by value, so the policy is tried once on
    random observations of ``env``'s shape, every output compared bitwise. The policy
    must draw no random numbers, and ``env`` is not stepped or reset.
    """
    primed = add_primers(env, policy)
    td = primed.full_observation_spec.zero()
    observation = td.get(keys.OBSERVATION)
    generator = torch.Generator().manual_seed(0)
    td.set(keys.OBSERVATION, torch.randn(observation.shape, generator=generator, dtype=observation.dtype))
    td.set(keys.IS_INIT, torch.ones(*td.shape, 1, dtype=torch.bool))
    whole = policy(td.clone())
    for start in range(0, td.shape[0], rows):
        alone = policy(td[start:start + rows].clone())
        # A key the policy declares may go unwritten on a step (a gate that queries no
        # one); what matters is that the block alone writes the same entries, bitwise.
        for key in policy.out_keys:
            mine, theirs = alone.get(key, None), whole.get(key, None)
            if mine is None or theirs is None:
                if (mine is None) != (theirs is None):
                    return False
                continue
            if not torch.equal(mine, theirs[start:start + rows]):
                return False
    return True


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
        """Called once the round's training is done; ``context.learner`` is the trained learner.

        Environment steps and expert queries made here are added to ``data``'s counts.
        """

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass
