"""Demonstration datasets: expert episodes as raw tensor files and JSON metadata.

A dataset folder (format 2) holds one raw file per tensor (``tensors/``) and
``metadata.json``: task, expert, specs, episode and transition counts, returns,
library version, and the table of the tensor files (key, shape, dtype, size,
XXH3-128 checksum). It is written into a temporary folder and renamed into place,
so a folder that exists is always complete; nothing in it is a pickle.

Loading checks everything it reads against the metadata and refuses, in one
line naming the file, the key and the cause, whatever disagrees: a missing field,
a truncated or altered file, counts or shapes that differ from the tensors,
episode ids out of order, NaN or inf in observations or labels. Folders of
format 1 (TorchRL's replay-buffer layout) still load, from their memory-mapped
files and JSON alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from torchrl_il import keys
from torchrl_il.data.tensor_files import (
    DatasetError,
    atomic_folder,
    read_json,
    read_tensor_table,
    read_tensordict_storage,
    write_tensor_table,
)
from torchrl_il.envs import make_env
from torchrl_il.io import atomic_write_json

__all__ = [
    "DemoDataset",
    "DatasetError",
    "DatasetMismatchError",
    "check_fits",
    "collect_demonstrations",
    "collect_episodes",
    "episodes_from_batch",
    "load_demonstrations",
    "read_metadata",
    "read_transitions",
    "save_demonstrations",
    "spec_summary",
    "split_by_episode",
]

METADATA_FILE = "metadata.json"
#: Where format 1 kept its TorchRL replay buffer.
BUFFER_DIR = "buffer"
#: Where format 2 keeps its tensor files.
TENSORS_DIR = "tensors"
#: The metadata field holding the table of tensor files.
TABLE_FIELD = "tensors"
FORMAT_VERSION = 2
FORMAT_VERSIONS = (1, 2)
REQUIRED_FIELDS = ("format_version", "task", "specs", "episodes", "transitions")
SPEC_SHAPES = ("observation_shape", "action_shape")
REQUIRED_KEYS = (keys.OBSERVATION, keys.EPISODE)
#: What a learner reads: a NaN or inf here would poison training silently.
FINITE_KEYS = (keys.OBSERVATION, keys.ACTION, keys.EXPERT_ACTION, (keys.NEXT, keys.OBSERVATION))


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


def save_demonstrations(dataset: DemoDataset, path: str | Path, *, replace: bool = False) -> Path:
    """Writes a dataset folder (format 2) atomically: a temporary folder renamed into place.

    Each tensor is a raw file under ``tensors/``; ``metadata.json`` holds the
    dataset's metadata, ``format_version`` 2 and the table of the tensors (key,
    shape, dtype, size, checksum). Nothing is pickled. The leftover of a write to
    the same folder that was killed is removed first.

    Args:
        dataset: the transitions and their metadata.
        path: the folder to create.
        replace: replace an existing folder instead of refusing it.

    Raises:
        FileExistsError: ``path`` exists (and ``replace`` is false).
    """
    path = Path(path)
    if path.exists() and not replace:
        raise FileExistsError(f"dataset folder {path} already exists; remove it or choose another")
    with atomic_folder(path, replace=replace) as tmp:
        table = write_tensor_table(dataset.data, tmp / TENSORS_DIR)
        metadata = {k: v for k, v in dataset.metadata.items() if k != TABLE_FIELD}
        metadata.update(format_version=FORMAT_VERSION, transitions=len(dataset), **{TABLE_FIELD: table})
        atomic_write_json(metadata, tmp / METADATA_FILE)
    return path


def _integer(metadata: dict, name: str, where: Path) -> int:
    value = metadata[name]
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise DatasetError(f"{where}: field {name!r} must be a non-negative integer, got {value!r}")
    return value


def read_metadata(path: str | Path, *, required: tuple[str, ...] = REQUIRED_FIELDS) -> dict:
    """A dataset folder's ``metadata.json``, with its required fields and their types checked.

    Raises:
        FileNotFoundError: ``path`` is not a dataset folder (no ``metadata.json``).
        DatasetError: the file is not a JSON object, lacks a required field, or a
            field has the wrong type or an unknown format version.
    """
    path = Path(path)
    meta_file = path / METADATA_FILE
    if not meta_file.is_file():
        raise FileNotFoundError(f"{path} is not a demonstration dataset (no {METADATA_FILE})")
    metadata = read_json(meta_file, what="dataset metadata")
    missing = [name for name in required if name not in metadata]
    if missing:
        raise DatasetError(f"{meta_file} lacks the field{'s' * (len(missing) > 1)} {', '.join(missing)}")
    version = metadata["format_version"]
    if version not in FORMAT_VERSIONS or isinstance(version, bool):
        raise DatasetError(f"{meta_file}: format_version {version!r} is not one of "
                           f"{', '.join(map(str, FORMAT_VERSIONS))} (written by a newer version?)")
    if version >= 2 and TABLE_FIELD not in metadata:
        raise DatasetError(f"{meta_file} lacks the field {TABLE_FIELD} (the table of its tensor files)")
    for name in ("episodes", "transitions"):
        if name in metadata:
            _integer(metadata, name, meta_file)
    if "task" in metadata and not isinstance(metadata["task"], str):
        raise DatasetError(f"{meta_file}: field 'task' must be a string, got {metadata['task']!r}")
    if "specs" in metadata:
        specs = metadata["specs"]
        if not isinstance(specs, dict) or not all(
            isinstance(specs.get(n), list) and all(isinstance(d, int) for d in specs[n]) for n in SPEC_SHAPES
        ):
            raise DatasetError(f"{meta_file}: field 'specs' must hold {' and '.join(SPEC_SHAPES)} as lists "
                               f"of integers, got {specs!r}")
    return metadata


def check_fits(metadata: dict, path: Path, *, task: str | None = None, env: EnvBase | None = None) -> None:
    """Refuses a dataset from another task, or whose specs differ from ``env``'s."""
    if task is not None and metadata.get("task") != task:
        raise DatasetMismatchError(
            f"dataset {path} was collected on task {metadata.get('task')!r}, not {task!r}"
        )
    if env is not None:
        expected = spec_summary(env)
        for name, value in expected.items():
            if metadata.get("specs", {}).get(name) != value:
                raise DatasetMismatchError(
                    f"dataset {path} has {name}={metadata.get('specs', {}).get(name)}, "
                    f"the task has {value}"
                )


def read_transitions(path: str | Path, metadata: dict, *, first_episode: int | None = 0) -> TensorDictBase:
    """The transitions of a dataset folder whose metadata :func:`read_metadata` returned, checked.

    Format 2 is read from its tensor table (sizes and checksums verified); format 1
    (TorchRL's replay-buffer layout) from its memory-mapped files and ``meta.json``
    only, without opening any pickle.

    Args:
        path: the dataset folder.
        metadata: its metadata.
        first_episode: the first episode id; ``None`` allows any (dense) range.

    Raises:
        DatasetError: a refused file, or tensors that disagree with the metadata:
            another number of transitions or episodes, episode ids that are not
            contiguous or not ``first_episode ..``, an observation or action size
            other than the specs', or non-finite observations or labels.
    """
    path = Path(path)
    meta_file = path / METADATA_FILE
    n = metadata["transitions"]
    if metadata["format_version"] >= 2:
        folder = path / TENSORS_DIR
        data = read_tensor_table(folder, metadata[TABLE_FIELD], length=n, where=str(meta_file))
        files = {tuple(e["key"]): folder / e["file"] for e in metadata[TABLE_FIELD]}
    else:
        storage = path / BUFFER_DIR / "storage"
        stored = read_json(storage / "storage_metadata.json", what="storage metadata").get("len")
        if stored != n:
            raise DatasetError(f"{meta_file} says {n} transitions, {storage / 'storage_metadata.json'} "
                               f"holds {stored!r}")
        data = read_tensordict_storage(storage, length=n, skip=("index",))
        files = {k: storage.joinpath(*k[:-1], f"{k[-1]}.memmap")
                 for k in map(_key_tuple, data.keys(include_nested=True, leaves_only=True))}
    for key in REQUIRED_KEYS:
        if key not in data.keys(include_nested=True):
            raise DatasetError(f"{meta_file}: the dataset has no {_dotted(key)} tensor")
    _check_specs(data, metadata, meta_file, files)
    _check_episodes(data.get(keys.EPISODE), metadata["episodes"], files[_key_tuple(keys.EPISODE)], first_episode)
    for key in FINITE_KEYS:
        if key in data.keys(include_nested=True):
            bad = int((~torch.isfinite(data.get(key))).sum())
            if bad:
                raise DatasetError(f"tensor file {files[_key_tuple(key)]} (key {_dotted(key)}) holds {bad} "
                                   f"non-finite entries (NaN or inf)")
    return data


def _key_tuple(key) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _dotted(key) -> str:
    return ".".join(_key_tuple(key))


def _check_specs(data: TensorDictBase, metadata: dict, meta_file: Path, files: dict) -> None:
    specs = metadata.get("specs")
    if not isinstance(specs, dict):
        return
    for key, spec in ((keys.OBSERVATION, "observation_shape"), ((keys.NEXT, keys.OBSERVATION), "observation_shape"),
                      (keys.ACTION, "action_shape"), (keys.EXPERT_ACTION, "action_shape")):
        if key in data.keys(include_nested=True):
            tensor = data.get(key)
            if list(tensor.shape[1:]) != specs[spec] or not tensor.is_floating_point():
                raise DatasetError(
                    f"tensor file {files[_key_tuple(key)]} (key {_dotted(key)}) holds "
                    f"{str(tensor.dtype).removeprefix('torch.')} of shape {list(tensor.shape[1:])} per transition, "
                    f"{meta_file} says {spec}={specs[spec]} (floating point)"
                )


def _check_episodes(episode: torch.Tensor, count: int, file: Path, first: int | None) -> None:
    where = f"tensor file {file} (key {keys.EPISODE})"
    if episode.dim() != 1 or episode.dtype not in (torch.int64, torch.int32):
        raise DatasetError(f"{where} must hold one integer id per transition, "
                           f"got {str(episode.dtype).removeprefix('torch.')} of shape {list(episode.shape)}")
    ids = torch.unique(episode)
    if ids.numel() != count:
        raise DatasetError(f"{where} holds {ids.numel()} episodes, the metadata says {count}")
    if not count:
        return
    runs = int((episode[1:] != episode[:-1]).sum()) + 1
    if runs != count:
        raise DatasetError(f"{where}: episode ids are not contiguous ({count} episodes in {runs} separate runs)")
    low, high = int(ids[0]), int(ids[-1])
    start = low if first is None else first
    if low != start or high != start + count - 1 or low < 0:
        raise DatasetError(f"{where}: episode ids run from {low} to {high}, expected {start} to {start + count - 1}")


def load_demonstrations(path: str | Path, *, task: str | None = None, env: EnvBase | None = None) -> DemoDataset:
    """Reads a dataset folder, checks that it is intact and that it fits the task.

    Nothing in the folder is unpickled: format 2 holds raw tensor files and JSON,
    and a format-1 folder (TorchRL's replay-buffer layout) is read from its
    memory-mapped files and JSON, leaving its pickles unopened. Files are opened
    read-only and never changed.

    Args:
        path: a folder written by :func:`save_demonstrations` (``scripts/collect_demos.py``).
        task: refuse the dataset unless it was collected on this task.
        env: refuse the dataset unless its observation and action specs match this env's.

    Raises:
        DatasetMismatchError: the dataset's task or specs differ, with both named.
        DatasetError: the folder is incomplete, corrupt, empty or disagrees with its
            metadata (one line naming the file, the key and the cause).
        FileNotFoundError: not a dataset folder.
    """
    path = Path(path)
    metadata = read_metadata(path)
    check_fits(metadata, path, task=task, env=env)
    if metadata["transitions"] == 0:
        raise DatasetError(f"dataset {path} holds no transitions ({path / METADATA_FILE})")
    data = read_transitions(path, metadata)
    return DemoDataset(data, {k: v for k, v in metadata.items() if k != TABLE_FIELD})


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
