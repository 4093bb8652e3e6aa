"""Collecting whole episodes with the expert in the loop, in one process or several.

One round of interactive imitation runs a policy (usually a :class:`MixturePolicy`)
for a number of episodes, possibly cut short, and keeps the labelled transitions.
In one process this is TorchRL's ``Collector`` over one (batched) environment;
with ``workers > 0`` it is ``MultiSyncCollector``, each worker stepping its own
batch of environments, built by its own factory, with its own copy of the policy.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import MultiSyncCollector
from torchrl.envs import EnvBase

from torchrl_il import keys
from torchrl_il.collectors.demonstrations import collect_episodes, episodes_from_batch
from torchrl_il.collectors.mixture import add_primers
from torchrl_il.envs import EnvSource, as_env, make_env

__all__ = ["TRANSITION_KEYS", "collect_rollouts", "make_multiprocess_collector"]

#: What a labelled transition keeps. Everything else the policies carried (a
#: recurrent learner's hidden state, the expert's or the mixture's memory, the
#: distribution parameters) is dropped, so no stale state enters a dataset.
TRANSITION_KEYS = (
    keys.OBSERVATION,
    keys.ACTION,
    keys.EXPERT_ACTION,
    keys.LEARNER_ACTION,
    keys.EXPERT_ACTED,
    keys.IS_INIT,
    keys.STEP_COUNT,
    keys.EPISODE,
    keys.PREV_ACTION,
    (keys.NEXT, keys.OBSERVATION),
    (keys.NEXT, keys.REWARD),
    (keys.NEXT, keys.DONE),
    (keys.NEXT, keys.TERMINATED),
    (keys.NEXT, keys.TRUNCATED),
    (keys.NEXT, keys.EPISODE_REWARD),
    # Chunk labels from the expert's own rollouts (:class:`~torchrl_il.collectors.ChunkLabeller`), where made.
    keys.EXPERT_ACTION_CHUNK,
    keys.CHUNK_IS_PAD,
)


def _task_env(task: str, seed: int, num_envs: int, episode_steps: int) -> EnvBase:
    return make_env(task, seed=seed, num_envs=num_envs, max_episode_steps=episode_steps)


def _primed_env(make: Callable[[], EnvBase], policy: TensorDictModuleBase) -> EnvBase:
    """A worker's environment, with the state entries the policy needs."""
    return add_primers(make(), policy)


def _worker_policy(policy: TensorDictModuleBase, generator_seed: int | None) -> TensorDictModuleBase:
    policy = copy.deepcopy(policy)
    if generator_seed is not None and hasattr(policy, "generator"):
        policy.generator = torch.Generator().manual_seed(generator_seed)
    return policy


def _batch_size(make: Callable[[], EnvBase]) -> int:
    env = make()
    try:
        return env.batch_size.numel() if env.batch_size else 1
    finally:
        env.close()


def make_multiprocess_collector(
    env: str | Sequence[Callable[[], EnvBase]],
    policy: TensorDictModuleBase,
    *,
    workers: int,
    num_envs: int,
    frames_per_batch: int,
    total_frames: int = -1,
    episode_steps: int = 1000,
    seed: int = 0,
    generator_seed: int | None = None,
) -> MultiSyncCollector:
    """TorchRL's ``MultiSyncCollector``: ``workers`` processes, each with its own batch of envs.

    With a task name, worker ``w`` steps a :class:`~torchrl_il.envs.BatchedDMControlEnv`
    of ``num_envs`` environments on task seeds ``seed + w * num_envs + i``, cut to
    ``episode_steps``; with one factory per worker, worker ``w`` runs what factory ``w``
    builds (``num_envs``, ``seed`` and ``episode_steps`` are then the factories'
    business). Each worker's environment gets the state entries the policy needs, and
    each worker its own copy of the policy (with a generator seeded
    ``generator_seed + w``). Batches stack the workers: ``[worker, env, time]``.
    """
    if isinstance(env, str):
        factories = [functools.partial(_task_env, env, seed + w * num_envs, num_envs, episode_steps)
                     for w in range(workers)]
    else:
        factories = list(env)
        if len(factories) != workers:
            raise ValueError(f"{len(factories)} env factories for {workers} workers; pass one per worker")
    return MultiSyncCollector(
        [functools.partial(_primed_env, make, policy) for make in factories],
        policy_factory=[functools.partial(_worker_policy, policy,
                                          None if generator_seed is None else generator_seed + w)
                        for w in range(workers)],
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        split_trajs=False,
        trust_policy=True,
        cat_results="stack",
    )


def collect_rollouts(
    env: EnvSource | Sequence[Callable[[], EnvBase]],
    policy: TensorDictModuleBase,
    num_episodes: int,
    *,
    episode_steps: int = 1000,
    seed: int = 0,
    num_envs: int = 16,
    workers: int = 0,
    generator_seed: int | None = None,
) -> TensorDictBase:
    """Runs ``policy`` for ``num_episodes`` episodes of at most ``episode_steps`` steps.

    With a task name, episode ``i`` runs on task seed ``seed + i`` (``num_envs``
    environments per process, ``workers`` processes), cut to ``episode_steps``. The
    result is flat, ordered by (episode within its environment, environment), with an
    ``"episode"`` id in ``0 .. num_episodes - 1`` and only :data:`TRANSITION_KEYS`.

    Args:
        env: a registered task name; or, in one process, a TorchRL environment (left
            open) or a factory of one; or, with ``workers``, a factory (called once
            per worker, so it should seed each call apart) or a list of one factory
            per worker. Environments passed in must end their episodes within
            ``episode_steps`` (``make_env(..., max_episode_steps=...)`` cuts them) and
            get the state entries the policy needs appended.
        policy: writes ``"action"`` (and whatever else it records).
        num_episodes: complete episodes to collect.
        episode_steps: cut episodes short after this many steps.
        seed: with a task name, the task seed of the first environment.
        num_envs: with a task name, environments stepped together in each process.
        workers: 0 collects in this process; ``n > 0`` uses ``MultiSyncCollector``
            with ``n`` worker processes (call from under ``if __name__ == "__main__":``
            in scripts, as for any spawning code).
        generator_seed: with workers, worker ``w``'s copy of the policy gets a
            generator seeded ``generator_seed + w`` (otherwise every copy would draw
            the same coin flips).

    Raises:
        ValueError: a count out of range, an environment instance with workers, or
            a list of factories whose length is not ``workers``.

    Example:
        >>> import functools
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> spec = make_env("cartpole_swingup").action_spec
        >>> expert = make_expert("cartpole_swingup", action_spec=spec, action_key="action")
        >>> collect_rollouts("cartpole_swingup", expert, 2, episode_steps=50).shape
        torch.Size([100])
        >>> factory = functools.partial(make_env, "cartpole_swingup", num_envs=2, max_episode_steps=50)
        >>> collect_rollouts(factory, expert, 2, episode_steps=50).shape
        torch.Size([100])
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be at least 1, got {num_episodes}")
    if workers < 0:
        raise ValueError(f"workers must be non-negative, got {workers}")
    if workers == 0:
        if isinstance(env, Sequence) and not isinstance(env, str):
            raise ValueError("a list of env factories needs workers > 0; pass one env or factory")
        env, built = as_env(env, seed=seed, num_envs=min(num_envs, num_episodes), max_episode_steps=episode_steps)
        env = add_primers(env, policy)
        data = collect_episodes(env, policy, num_episodes, max_steps=episode_steps)
        if built:
            env.close()
        return data.select(*TRANSITION_KEYS, strict=False)
    if isinstance(env, EnvBase):
        raise ValueError("collect_rollouts with workers needs a task name or env factories, not an environment")
    if isinstance(env, str):
        per_worker = min(num_envs, math.ceil(num_episodes / workers))
    else:
        env = list(env) if isinstance(env, Sequence) else [env] * workers
        per_worker = _batch_size(env[0])
    rounds = math.ceil(num_episodes / (workers * per_worker))
    frames = workers * per_worker * episode_steps
    collector = make_multiprocess_collector(
        env, policy, workers=workers, num_envs=per_worker, frames_per_batch=frames,
        total_frames=frames * rounds, episode_steps=episode_steps, seed=seed, generator_seed=generator_seed,
    )
    try:
        batches = [batch.clone() for batch in collector]
    finally:
        collector.shutdown()
    # [worker, env, time] -> [env, time], environment w * per_worker + j.
    batches = [b.reshape(workers * per_worker, -1) for b in batches]
    data = torch.cat(batches, 1) if len(batches) > 1 else batches[0]
    data = episodes_from_batch(data, num_episodes, max_steps=episode_steps)
    return data.select(*TRANSITION_KEYS, strict=False)
