"""Collecting whole episodes with the expert in the loop, in one process or several.

One round of interactive imitation runs a policy (usually a :class:`MixturePolicy`)
for a number of episodes, possibly cut short, and keeps the labelled transitions.
In one process this is TorchRL's ``Collector`` over one (batched) environment;
with ``workers > 0`` it is one of TorchRL's collectors over worker processes
(:data:`COLLECTORS`), each worker stepping its own share of the environments, built
by its own factory, with its own copy of the policy.

Whatever the number of workers and the collector, a batch of episodes runs on the
same environments: ``min(num_envs, num_episodes)`` of them in all, environment ``g``
(its global index) on task seed ``seed + g``, split into consecutive blocks between
the workers, and a policy that draws random numbers draws environment ``g``'s from a
generator keyed on ``g`` (:meth:`MixturePolicy.seed_environments`). The episodes
collected are then the same, step for step, as in one process.
"""

from __future__ import annotations

import copy
import functools
import math
import socket
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.collectors.distributed import DistributedCollector
from torchrl.data.utils import CloudpickleWrapper
from torchrl.envs import EnvBase

from torchrl_il import keys
from torchrl_il.collectors.demonstrations import collect_episodes, episodes_from_batch
from torchrl_il.collectors.mixture import add_primers
from torchrl_il.envs import EnvSource, as_env, make_env

__all__ = ["COLLECTORS", "TRANSITION_KEYS", "collect_rollouts", "environment_layout", "make_multiprocess_collector"]

#: The TorchRL collectors that step the environments in worker processes:
#: ``"multi_sync"``, ``MultiSyncCollector`` (worker processes of this one);
#: ``"distributed"``, ``torchrl.collectors.distributed.DistributedCollector`` with its
#: ``mp`` launcher (local processes joined by ``torch.distributed``, the same collector
#: that its ``submitit`` launcher spreads over cluster nodes).
COLLECTORS = ("multi_sync", "distributed")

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


def _worker_policy(policy: TensorDictModuleBase, generator_seed: int | None, first: int,
                   count: int) -> TensorDictModuleBase:
    """A worker's copy of ``policy``, its environments ``first .. first + count - 1`` seeded apart."""
    policy = copy.deepcopy(policy)
    if generator_seed is not None and callable(getattr(policy, "seed_environments", None)):
        policy.seed_environments(generator_seed, first, count)
    return policy


def _batch_size(make: Callable[[], EnvBase]) -> int:
    env = make()
    try:
        return env.batch_size.numel() if env.batch_size else 1
    finally:
        env.close()


def environment_layout(num_episodes: int, num_envs: int, workers: int) -> tuple[int, int, int]:
    """How a batch of episodes spreads over processes: ``(environments, processes, per_process)``.

    The batch runs on ``min(num_envs, num_episodes)`` environments whatever ``workers``
    is (what one process would step), on at most as many processes as environments;
    process ``w`` steps environments ``w * per_process`` and up. Where the environments
    do not split evenly the last process steps spare ones, whose episodes are dropped.

    Example:
        >>> environment_layout(32, 16, 2)
        (16, 2, 8)
        >>> environment_layout(5, 16, 2)
        (5, 2, 3)
    """
    if min(num_episodes, num_envs, workers) < 1:
        raise ValueError(f"num_episodes, num_envs and workers must be at least 1, got "
                         f"{num_episodes}, {num_envs} and {workers}")
    envs = min(num_envs, num_episodes)
    processes = min(workers, envs)
    return envs, processes, math.ceil(envs / processes)


def _free_port() -> int:
    """A TCP port nobody listens on now, for the distributed collector's rendezvous."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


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
    collector: str = "multi_sync",
):
    """A TorchRL collector over ``workers`` processes, each with its own batch of envs.

    With a task name, worker ``w`` steps a :class:`~torchrl_il.envs.BatchedDMControlEnv`
    of ``num_envs`` environments on task seeds ``seed + w * num_envs + i``, cut to
    ``episode_steps``; with one factory per worker, worker ``w`` runs what factory ``w``
    builds (``num_envs`` is then the size of each factory's batch, ``seed`` and
    ``episode_steps`` the factories' business). Each worker's environment gets the state
    entries the policy needs, and each worker its own copy of the policy; a policy
    with ``seed_environments`` (:class:`MixturePolicy`) gives environment ``g = w *
    num_envs + i`` a generator keyed on ``(generator_seed, g)``.

    Args:
        collector: one of :data:`COLLECTORS`: ``"multi_sync"`` (``MultiSyncCollector``;
            batches stack the workers, ``[worker, env, time]``) or ``"distributed"``
            (``DistributedCollector(launcher="mp", sync=True)`` over one ``Collector``
            per worker; batches stack the workers the same way).

    Raises:
        ValueError: an unknown ``collector``, or a list of factories whose length is not ``workers``.
    """
    if collector not in COLLECTORS:
        raise ValueError(f"unknown collector {collector!r}; valid choices: {', '.join(COLLECTORS)}")
    if isinstance(env, str):
        factories = [functools.partial(_task_env, env, seed + w * num_envs, num_envs, episode_steps)
                     for w in range(workers)]
    else:
        factories = list(env)
        if len(factories) != workers:
            raise ValueError(f"{len(factories)} env factories for {workers} workers; pass one per worker")
    envs = [functools.partial(_primed_env, make, policy) for make in factories]
    policies = [functools.partial(_worker_policy, policy, generator_seed, w * num_envs, num_envs)
                for w in range(workers)]
    if collector == "multi_sync":
        return MultiSyncCollector(
            envs, policy_factory=policies, frames_per_batch=frames_per_batch, total_frames=total_frames,
            split_trajs=False, trust_policy=True, cat_results="stack",
        )
    # Workers joined by torch.distributed (gloo), started here by the mp launcher; sync
    # stacks their batches as MultiSyncCollector does. The port is a free one, so that two
    # collections on one machine do not meet.
    # The policy copies travel by value (cloudpickle, as TorchRL sends the env factories): by
    # torch's shared-memory file descriptors, tensors a run had shared with its background
    # evaluator did not open in the spawned workers ("unable to resize file").
    return DistributedCollector(
        envs, policy_factory=[CloudpickleWrapper(p) for p in policies], frames_per_batch=frames_per_batch,
        total_frames=total_frames, collector_class=Collector, collector_kwargs={"trust_policy": True}, sync=True,
        launcher="mp", tcp_port=_free_port(),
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
    collector: str = "multi_sync",
) -> TensorDictBase:
    """Runs ``policy`` for ``num_episodes`` episodes of at most ``episode_steps`` steps.

    With a task name, the episodes run on ``min(num_envs, num_episodes)`` environments
    in all, environment ``g`` on task seed ``seed + g`` (its episodes back to back),
    split between ``workers`` processes (:func:`environment_layout`), cut to
    ``episode_steps``. The result is flat, ordered by (episode within its environment,
    environment), with an ``"episode"`` id in ``0 .. num_episodes - 1`` and only
    :data:`TRANSITION_KEYS`; it is the same whatever ``workers`` and ``collector`` are,
    for a policy that draws its random numbers per environment (``generator_seed``).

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
        num_envs: with a task name, environments stepped together, in all processes.
        workers: 0 collects in this process; ``n > 0`` collects with ``n`` worker
            processes through ``collector`` (call from under ``if __name__ ==
            "__main__":`` in scripts, as for any spawning code).
        generator_seed: a policy with ``seed_environments`` (:class:`MixturePolicy`)
            draws environment ``g``'s coins and noise from a generator keyed on
            ``(generator_seed, g)``, in this process or in the worker that steps it;
            ``None`` leaves the policy's generator as it is (in one process only).
        collector: with workers, one of :data:`COLLECTORS`.

    Raises:
        ValueError: a count out of range, an unknown collector, an environment instance
            with workers, or a list of factories whose length is not ``workers``.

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
    if collector not in COLLECTORS:
        raise ValueError(f"unknown collector {collector!r}; valid choices: {', '.join(COLLECTORS)}")
    if workers == 0:
        if isinstance(env, Sequence) and not isinstance(env, str):
            raise ValueError("a list of env factories needs workers > 0; pass one env or factory")
        env, built = as_env(env, seed=seed, num_envs=min(num_envs, num_episodes), max_episode_steps=episode_steps)
        env = add_primers(env, policy)
        if generator_seed is not None and callable(getattr(policy, "seed_environments", None)):
            policy.seed_environments(generator_seed, 0, env.batch_size.numel() if env.batch_size else 1)
        data = collect_episodes(env, policy, num_episodes, max_steps=episode_steps)
        if built:
            env.close()
        return data.select(*TRANSITION_KEYS, strict=False)
    if isinstance(env, EnvBase):
        raise ValueError("collect_rollouts with workers needs a task name or env factories, not an environment")
    if isinstance(env, str):
        envs, workers, per_worker = environment_layout(num_episodes, num_envs, workers)
    else:
        env = list(env) if isinstance(env, Sequence) else [env] * workers
        per_worker = _batch_size(env[0])
        envs = workers * per_worker
    rounds = math.ceil(num_episodes / envs)
    frames = workers * per_worker * episode_steps
    multiprocess = make_multiprocess_collector(
        env, policy, workers=workers, num_envs=per_worker, frames_per_batch=frames,
        total_frames=frames * rounds, episode_steps=episode_steps, seed=seed, generator_seed=generator_seed,
        collector=collector,
    )
    try:
        # [worker, env, time] -> [env, time], environment w * per_worker + j. The distributed
        # collector's batches are lazy stacks of the workers', whose reshape keeps the worker
        # dimension apart: they are made dense first.
        batches = [batch.clone().contiguous().reshape(workers * per_worker, -1) for batch in multiprocess]
    finally:
        multiprocess.shutdown()
    data = torch.cat(batches, 1) if len(batches) > 1 else batches[0]
    # The spare environments of an uneven split are dropped.
    data = episodes_from_batch(data[:envs], num_episodes, max_steps=episode_steps)
    return data.select(*TRANSITION_KEYS, strict=False)

