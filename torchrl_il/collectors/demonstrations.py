"""Collecting whole expert episodes with TorchRL's ``Collector``.

:func:`collect_episodes` runs any policy over a (batched) environment until enough
complete episodes are in and orders them deterministically; :func:`collect_demonstrations`
lets the expert act and returns a :class:`~torchrl_il.data.DemoDataset`.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from torchrl_il import __version__, keys
from torchrl_il.collectors.mixture import add_primers
from torchrl_il.data.demonstrations import FORMAT_VERSION, DemoDataset, spec_summary
from torchrl_il.envs import EnvSource, as_env, rollout_steps

__all__ = ["collect_demonstrations", "collect_episodes", "episodes_from_batch"]


class _CopyToAction(TensorDictModule):
    """Executes the expert's label: ``"action" <- "expert_action"``."""

    def __init__(self) -> None:
        super().__init__(lambda a: a, in_keys=[keys.EXPERT_ACTION], out_keys=[keys.ACTION])


def collect_episodes(
    env: EnvBase, policy: TensorDictModuleBase, num_episodes: int, *, max_steps: int = 1000
) -> TensorDictBase:
    """Runs a TorchRL ``Collector`` until ``num_episodes`` complete episodes are in.

    Every environment of the batch runs episodes back to back. Episodes are told
    apart by ``"is_init"`` and ordered by (episode index within its environment,
    environment index), so the result is deterministic for a seeded env, and the
    first ``num_envs`` episodes are the first episodes of task seeds ``seed + i``.
    The environment is left open: whoever built it closes it.

    Returns:
        A flat TensorDict of transitions with an ``"episode"`` id (0..num_episodes-1).
    """
    num_envs = env.batch_size.numel() if env.batch_size else 1
    rounds = math.ceil(num_episodes / num_envs)
    frames_per_batch = num_envs * max_steps
    # The batch is copied out of the collector's reused buffer, and episodes come
    # from the init flags, so the collector's own per-step bookkeeping is not needed.
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=frames_per_batch * rounds,
        split_trajs=False,
        trust_policy=True,
        track_traj_ids=False,
        return_same_td=True,
    )
    batches = [batch.reshape(num_envs, -1).clone() for batch in collector]
    collector.shutdown(close_env=False)
    data = torch.cat(batches, 1) if len(batches) > 1 else batches[0]  # [env, time]
    return episodes_from_batch(data, num_episodes, max_steps=max_steps)


def episodes_from_batch(data: TensorDictBase, num_episodes: int, *, max_steps: int = 1000) -> TensorDictBase:
    """The first ``num_episodes`` complete episodes of an ``[env, time]`` batch, flat.

    Episodes are told apart by ``"is_init"`` and ordered by (episode index within
    its environment, environment index); each transition gets its ``"episode"`` id.
    ``max_steps`` only names the cap in the error raised when too few episodes ended.
    """
    num_envs = data.shape[0]
    index_in_env = data.get(keys.IS_INIT).squeeze(-1).long().cumsum(1) - 1
    order_key = index_in_env * num_envs + torch.arange(num_envs).unsqueeze(1)
    data = data.reshape(-1)
    order_key = order_key.reshape(-1)
    done = data.get((keys.NEXT, keys.DONE)).reshape(-1)
    finished = torch.unique(order_key[done])
    if finished.numel() < num_episodes:
        raise RuntimeError(
            f"collected {finished.numel()} complete episodes, expected {num_episodes}: "
            f"episodes longer than max_steps={max_steps}?"
        )
    kept = finished[:num_episodes]  # torch.unique sorts
    episode_of = torch.full((int(order_key.max()) + 1,), -1, dtype=torch.long)
    episode_of[kept] = torch.arange(num_episodes)
    episode = episode_of[order_key]
    mask = episode >= 0
    data = data[mask]
    data.set(keys.EPISODE, episode[mask])
    return data[torch.argsort(data.get(keys.EPISODE), stable=True)]


def collect_demonstrations(
    env: EnvSource,
    expert: TensorDictModuleBase,
    num_episodes: int,
    *,
    task: str | None = None,
    seed: int = 0,
    num_envs: int = 16,
    expert_name: str = "scripted",
    max_steps: int | None = None,
) -> DemoDataset:
    """Collects expert episodes with a TorchRL ``Collector``.

    The expert acts (``"action"`` is its label) and its label is kept as
    ``"expert_action"``, the training target.

    Args:
        env: a TorchRL environment (batched or not), a factory of one, or a registered
            task name, built as ``make_env(task, seed=seed, num_envs=min(num_envs,
            num_episodes))``. An environment passed in is left open, with the
            expert's state entries appended to it where it has any.
        expert: writes ``"expert_action"`` from ``"observation"``.
        num_episodes: how many complete episodes.
        task: the task name recorded in the metadata; needed unless ``env`` is one.
        seed: with a task name, the first environment's task seed (environment i
            gets ``seed + i``); recorded in the metadata.
        num_envs: with a task name, environments stepped together.
        expert_name: recorded in the metadata.
        max_steps: the longest episode the environment runs; ``None``, the task's
            :func:`~torchrl_il.envs.rollout_steps` (1000, or a TorchRL task's shorter episodes).

    Raises:
        ValueError: ``num_episodes`` is below 1, or no task name is known.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> spec = make_env("cartpole_balance").action_spec
        >>> expert = make_expert("cartpole_balance", action_spec=spec)
        >>> collect_demonstrations("cartpole_balance", expert, 2).num_episodes
        2
        >>> env = make_env("cartpole_balance", seed=7, num_envs=2, max_episode_steps=50)
        >>> collect_demonstrations(env, expert, 2, task="cartpole_balance").data.shape
        torch.Size([100])
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be at least 1, got {num_episodes}")
    if isinstance(env, str):
        task = env
    if task is None:
        raise ValueError("collect_demonstrations needs task= (the task name recorded in the metadata) "
                         "when env is not a task name")
    if max_steps is None:
        max_steps = rollout_steps(task)
    env, built = as_env(env, seed=seed, num_envs=min(num_envs, num_episodes))
    env = add_primers(env, expert)
    policy = TensorDictSequential(expert, _CopyToAction())
    data = collect_episodes(env, policy, num_episodes, max_steps=max_steps)
    done = data.get((keys.NEXT, keys.DONE)).reshape(-1)
    returns = data.get((keys.NEXT, keys.EPISODE_REWARD)).reshape(-1)[done]
    if built:
        env.close()
    metadata = {
        "format_version": FORMAT_VERSION,
        "task": task,
        "expert": expert_name,
        "specs": spec_summary(env),
        "episodes": num_episodes,
        "transitions": data.shape[0],
        "returns": returns.tolist(),
        "return_mean": returns.mean().item(),
        "seed": seed,
        "library_version": __version__,
    }
    return DemoDataset(data, metadata)
