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

from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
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
from torchrl_il.data.sources import CORRECTIVE
from torchrl_il.io import atomic_write_json

__all__ = [
    "DemoDataset",
    "DatasetError",
    "DatasetMismatchError",
    "check_fits",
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
    """Refuses a dataset from another task, or whose specs differ from ``env``'s.

    A dataset converted from another format (``"converted_from"``) that does not name
    its task, or lacks a spec (a LeRobot dataset has no action bounds), is checked on
    what it has.
    """
    converted = isinstance(metadata.get("converted_from"), dict)
    source = metadata["converted_from"].get("path", path) if converted else path
    if task is not None and metadata.get("task") != task and not (converted and metadata.get("task") is None):
        raise DatasetMismatchError(
            f"dataset {source} was collected on task {metadata.get('task')!r}, not {task!r}"
        )
    if env is not None:
        expected = spec_summary(env)
        for name, value in expected.items():
            if converted and name not in metadata.get("specs", {}):
                continue
            if metadata.get("specs", {}).get(name) != value:
                raise DatasetMismatchError(
                    f"dataset {source} has {name}={metadata.get('specs', {}).get(name)}, "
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
    # Corrective labels are single perturbed states tagged with the demonstration
    # episode they perturb: they need not lie next to that episode's transitions.
    trajectory = None
    if keys.SOURCE in data.keys():
        trajectory = data.get(keys.SOURCE).reshape(-1) != CORRECTIVE
    _check_episodes(data.get(keys.EPISODE), metadata["episodes"], files[_key_tuple(keys.EPISODE)], first_episode,
                    trajectory)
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


def _check_episodes(episode: torch.Tensor, count: int, file: Path, first: int | None,
                    trajectory: torch.Tensor | None = None) -> None:
    """Refuses episode ids that are not ``count`` contiguous runs of consecutive ids.

    ``trajectory`` marks the transitions of whole episodes; the others (corrective
    labels) must carry ids of those episodes, wherever they lie.
    """
    where = f"tensor file {file} (key {keys.EPISODE})"
    if episode.dim() != 1 or episode.dtype not in (torch.int64, torch.int32):
        raise DatasetError(f"{where} must hold one integer id per transition, "
                           f"got {str(episode.dtype).removeprefix('torch.')} of shape {list(episode.shape)}")
    ids = torch.unique(episode)
    if ids.numel() != count:
        raise DatasetError(f"{where} holds {ids.numel()} episodes, the metadata says {count}")
    if not count:
        return
    in_episodes = episode if trajectory is None else episode[trajectory]
    runs = int((in_episodes[1:] != in_episodes[:-1]).sum()) + 1 if in_episodes.numel() else 0
    if runs != count:
        raise DatasetError(f"{where}: episode ids are not contiguous ({count} episodes in {runs} separate runs)")
    low, high = int(ids[0]), int(ids[-1])
    start = low if first is None else first
    if low != start or high != start + count - 1 or low < 0:
        raise DatasetError(f"{where}: episode ids run from {low} to {high}, expected {start} to {start + count - 1}")


def load_demonstrations(path: str | Path, *, task: str | None = None, env: EnvBase | None = None,
                        format: str = "auto") -> DemoDataset:  # noqa: A002 - the data.format option
    """Reads a dataset folder, checks that it is intact and that it fits the task.

    Nothing in the folder is unpickled: format 2 holds raw tensor files and JSON,
    and a format-1 folder (TorchRL's replay-buffer layout) is read from its
    memory-mapped files and JSON, leaving its pickles unopened. Files are opened
    read-only and never changed. A Minari dataset or LeRobot v3 folder is converted
    once into this form (cached, :mod:`~torchrl_il.data.interchange`) and checked
    the same way.

    Args:
        path: a folder written by :func:`save_demonstrations` (``scripts/collect_demos.py``),
            a Minari dataset folder or a LeRobot v3 folder.
        task: refuse the dataset unless it was collected on this task.
        env: refuse the dataset unless its observation and action specs match this env's.
        format: ``"auto"`` (recognise the folder), ``"native"``, ``"minari"`` or ``"lerobot"``.

    Raises:
        DatasetMismatchError: the dataset's task or specs differ, with both named.
        DatasetError: the folder is incomplete, corrupt, empty or disagrees with its
            metadata (one line naming the file, the key and the cause).
        FileNotFoundError: not a dataset folder.
    """
    from torchrl_il.data.interchange import FORMATS, detect_format, load_converted

    path = Path(path)
    if format not in FORMATS:
        raise ValueError(f"data.format={format!r} is not one of {', '.join(FORMATS)}")
    if format == "auto":
        format = detect_format(path)
    if format != "native":
        if not path.is_dir():
            raise FileNotFoundError(f"{format} dataset {path} does not exist or is not a folder")
        return load_converted(path, format, task=task, env=env)
    metadata = read_metadata(path)
    check_fits(metadata, path, task=task, env=env)
    if metadata["transitions"] == 0:
        raise DatasetError(f"dataset {path} holds no transitions ({path / METADATA_FILE})")
    data = read_transitions(path, metadata)
    return DemoDataset(data, {k: v for k, v in metadata.items() if k != TABLE_FIELD})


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
