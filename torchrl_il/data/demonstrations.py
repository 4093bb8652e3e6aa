"""Demonstration datasets: expert episodes in a replay buffer over memory-mapped storage.

A dataset folder holds the TorchRL replay buffer (``buffer/``, memory-mapped tensors)
and ``metadata.json`` (task, expert, specs, episode count, returns, library version).
It is written into a temporary folder and renamed into place, so a folder that exists
is always complete.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase

from torchrl_il import keys
from torchrl_il.envs import make_env

__all__ = [
    "DemoDataset",
    "DatasetMismatchError",
    "collect_demonstrations",
    "collect_episodes",
    "episodes_from_batch",
    "load_demonstrations",
    "save_demonstrations",
    "spec_summary",
    "split_by_episode",
]

METADATA_FILE = "metadata.json"
BUFFER_DIR = "buffer"
FORMAT_VERSION = 1


class DatasetMismatchError(ValueError):
    """A dataset does not belong to the task it is used with."""


def spec_summary(env: EnvBase) -> dict:
    """The parts of an environment's specs a dataset must agree with."""
    obs = env.observation_spec[keys.OBSERVATION]
    act = env.action_spec
    return {
        "observation_shape": list(obs.shape[-1:]),
        "action_shape": list(act.shape[-1:]),
        "action_low": act.space.low.reshape(-1)[-act.shape[-1]:].tolist(),
        "action_high": act.space.high.reshape(-1)[-act.shape[-1]:].tolist(),
    }


@dataclass
class DemoDataset:
    """Expert transitions and what they came from.

    Attributes:
        data: a flat TensorDict of transitions with ``"observation"``, ``"action"``,
            ``"expert_action"``, ``("next", ...)`` and an ``"episode"`` id per transition.
        metadata: task, expert, specs, episode count and per-episode returns.
    """

    data: TensorDictBase
    metadata: dict = field(default_factory=dict)

    @property
    def num_episodes(self) -> int:
        return int(self.metadata["episodes"])

    def __len__(self) -> int:
        return self.data.shape[0]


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
    collector.shutdown()
    data = torch.cat(batches, 1) if len(batches) > 1 else batches[0]  # [env, time]
    return episodes_from_batch(data, num_episodes, max_steps=max_steps)


def episodes_from_batch(data: TensorDictBase, num_episodes: int, *, max_steps: int = 1000) -> TensorDictBase:
    """The first ``num_episodes`` complete episodes of an ``[env, time]`` batch, flat.

    Episodes are told apart by ``"is_init"`` and ordered by (episode index within
    its environment, environment index); each transition gets its ``"episode"`` id.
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


def save_demonstrations(dataset: DemoDataset, path: str | Path) -> Path:
    """Writes a dataset folder atomically (temporary folder renamed into place)."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"dataset folder {path} already exists; remove it or choose another")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        storage = LazyMemmapStorage(len(dataset), scratch_dir=tmp / BUFFER_DIR / "storage")
        buffer = TensorDictReplayBuffer(storage=storage)
        buffer.extend(dataset.data)
        buffer.dumps(tmp / BUFFER_DIR)
        with open(tmp / METADATA_FILE, "w") as f:
            json.dump(dataset.metadata, f, indent=2)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def load_demonstrations(path: str | Path, *, task: str | None = None, env: EnvBase | None = None) -> DemoDataset:
    """Reads a dataset folder and checks that it fits the task.

    Args:
        path: a folder written by :func:`save_demonstrations` (``scripts/collect_demos.py``).
        task: refuse the dataset unless it was collected on this task.
        env: refuse the dataset unless its observation and action specs match this env's.

    Raises:
        DatasetMismatchError: the dataset's task or specs differ, with both named.
        FileNotFoundError: not a dataset folder.
    """
    path = Path(path)
    meta_file = path / METADATA_FILE
    if not meta_file.is_file():
        raise FileNotFoundError(f"{path} is not a demonstration dataset (no {METADATA_FILE})")
    metadata = json.loads(meta_file.read_text())
    if task is not None and metadata["task"] != task:
        raise DatasetMismatchError(
            f"dataset {path} was collected on task {metadata['task']!r}, not {task!r}"
        )
    if env is not None:
        expected = spec_summary(env)
        for name, value in expected.items():
            if metadata["specs"].get(name) != value:
                raise DatasetMismatchError(
                    f"dataset {path} has {name}={metadata['specs'].get(name)}, "
                    f"the task has {value}"
                )
    storage = LazyMemmapStorage(metadata["transitions"])
    buffer = TensorDictReplayBuffer(storage=storage)
    buffer.loads(path / BUFFER_DIR)
    return DemoDataset(buffer[:], metadata)


def collect_demonstrations(
    task: str,
    expert: TensorDictModuleBase,
    num_episodes: int,
    *,
    seed: int = 0,
    num_envs: int = 16,
    expert_name: str = "scripted",
) -> DemoDataset:
    """Collects expert episodes with a TorchRL ``Collector`` over the batched task env.

    The expert acts (``"action"`` is its label) and its label is kept as
    ``"expert_action"``, the training target.

    Args:
        task: a registered task name.
        expert: writes ``"expert_action"`` from ``"observation"``.
        num_episodes: how many complete episodes.
        seed: the first environment's task seed (environment i gets ``seed + i``).
        num_envs: environments stepped together.
        expert_name: recorded in the metadata.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> env = make_env("cartpole_balance")
        >>> demos = collect_demonstrations("cartpole_balance", make_expert(
        ...     "cartpole_balance", action_spec=env.action_spec), 2)
        >>> demos.num_episodes
        2
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be at least 1, got {num_episodes}")
    env = make_env(task, seed=seed, num_envs=min(num_envs, num_episodes))
    primer = getattr(expert, "make_primer", lambda: None)()
    if primer is not None:
        env = env.append_transform(primer)
    policy = TensorDictSequential(expert, _CopyToAction())
    data = collect_episodes(env, policy, num_episodes)
    done = data.get((keys.NEXT, keys.DONE)).reshape(-1)
    returns = data.get((keys.NEXT, keys.EPISODE_REWARD)).reshape(-1)[done]
    env.close()
    import torchrl_il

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
        "library_version": torchrl_il.__version__,
    }
    return DemoDataset(data, metadata)


def split_by_episode(
    dataset: DemoDataset, val_episodes: int
) -> tuple[TensorDictBase, TensorDictBase | None]:
    """Splits a dataset into train and validation transitions by whole episodes.

    The last ``val_episodes`` episodes (by id) go to validation, so no episode is
    split between the two.

    Returns:
        ``(train, val)``; ``val`` is ``None`` when ``val_episodes`` is 0.
    """
    n = dataset.num_episodes
    if not 0 <= val_episodes < n:
        raise ValueError(f"val_episodes must be in [0, {n - 1}] for {n} episodes, got {val_episodes}")
    episode = dataset.data.get(keys.EPISODE)
    is_val = episode >= n - val_episodes
    train = dataset.data[~is_val]
    val = dataset.data[is_val] if val_episodes else None
    return train, val
