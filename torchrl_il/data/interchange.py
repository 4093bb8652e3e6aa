"""Datasets in the formats the field shares: export to Minari and LeRobot v3, import from them.

:func:`export_dataset` writes a project dataset (a demonstrations folder, or an
interactive run folder's aggregated rounds) as a Minari dataset
(:mod:`~torchrl_il.data.minari_format`) or a LeRobot v3 folder
(:mod:`~torchrl_il.data.lerobot_format`). :func:`converted_folder` turns a Minari or
LeRobot folder into the project's checked form once: the conversion is kept in the
cache folder (``TORCHRL_IL_CACHE``, under ``datasets/``) keyed on the XXH3-128 hash of
the source's files, so a changed source is converted again, and the project's loader
then checks it as it checks a native dataset (spec check against the task, sizes,
episode ids, finite values). Nothing read runs code: HDF5 and parquet are read as
plain numeric arrays.
"""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import Literal

import torch
import xxhash

from torchrl_il import keys
from torchrl_il.cache import cache_dir
from torchrl_il.data.demonstrations import (
    FORMAT_VERSION,
    METADATA_FILE,
    DemoDataset,
    load_demonstrations,
    read_metadata,
    read_transitions,
    save_demonstrations,
)
from torchrl_il.data.lerobot_format import is_lerobot_dataset, read_lerobot, write_lerobot
from torchrl_il.data.minari_format import is_minari_dataset, minari_dataset_path, read_minari, write_minari
from torchrl_il.data.steps import step_columns, transitions_from_columns
from torchrl_il.data.tensor_files import DatasetError
from torchrl_il.io import load_torch_file

__all__ = ["EXPORT_FORMATS", "FORMATS", "converted_folder", "detect_format", "export_dataset", "load_converted",
           "minari_dataset_path", "read_project_dataset", "source_hash"]

#: The formats a dataset folder can be in (``data.format``; ``auto`` recognises the folder).
FORMATS = ("auto", "native", "minari", "lerobot")
EXPORT_FORMATS = ("minari", "lerobot")
#: Under the cache folder: one converted dataset per source format and content hash.
CACHE_PART = "datasets"
_READERS = {"minari": read_minari, "lerobot": read_lerobot}


def detect_format(path: str | Path) -> Literal["native", "minari", "lerobot"]:
    """Which format the dataset folder ``path`` is in.

    Raises:
        FileNotFoundError: ``path`` is none of them, naming what each holds.
    """
    path = Path(path)
    if is_minari_dataset(path):
        return "minari"
    if is_lerobot_dataset(path):
        return "lerobot"
    if (path / METADATA_FILE).is_file():
        return "native"
    raise FileNotFoundError(
        f"{path} is not a demonstration dataset (no {METADATA_FILE}; a Minari dataset holds "
        f"data/main_data.hdf5, a LeRobot v3 dataset meta/info.json)"
    )


def source_hash(path: str | Path) -> str:
    """The XXH3-128 hash of a folder's files: their relative paths, sizes and bytes."""
    path = Path(path)
    digest = xxhash.xxh3_128()
    for file in sorted(p for p in path.rglob("*") if p.is_file()):
        rel = file.relative_to(path).as_posix()
        digest.update(f"{rel}\0{file.stat().st_size}\0".encode())
        with open(file, "rb") as f:
            while chunk := f.read(1 << 20):
                digest.update(chunk)
    return digest.hexdigest()


def _convert(path: Path, fmt: str, out: Path) -> Path:
    columns, metadata = _READERS[fmt](path)
    where = f"{fmt} dataset {path}"
    data = transitions_from_columns(columns, where=where)
    episodes = int(torch.unique(data.get(keys.EPISODE)).numel())
    metadata = {**metadata, "format_version": FORMAT_VERSION, "episodes": episodes,
                "transitions": data.shape[0], "converted_from": {"format": fmt, "path": str(path)}}
    try:
        return save_demonstrations(DemoDataset(data, metadata), out)
    except OSError:
        # Another process (a sweep's other job) converted the same source meanwhile: the same bytes.
        if (out / METADATA_FILE).is_file():
            return out
        raise


def converted_folder(path: str | Path, fmt: Literal["minari", "lerobot"], *, scratch: Path | None = None) -> Path:
    """The project-format folder of a Minari or LeRobot dataset, converted once and cached.

    Args:
        path: the source folder.
        fmt: its format.
        scratch: where to convert when caching is off (``TORCHRL_IL_CACHE=off``).

    Raises:
        DatasetError: the source cannot be read or converted (one line naming the file).
    """
    path = Path(path)
    root = cache_dir(CACHE_PART)
    if root is None:
        if scratch is None:
            raise ValueError("converted_folder needs scratch= when the cache is off")
        return _convert(path, fmt, scratch / "converted")
    target = root / f"{fmt}-{source_hash(path)}"
    if (target / METADATA_FILE).is_file():
        return target
    return _convert(path, fmt, target)


def load_converted(path: str | Path, fmt: Literal["minari", "lerobot"], **check) -> DemoDataset:
    """A Minari or LeRobot dataset in the project's form, checked as :func:`load_demonstrations` checks.

    Args:
        path: the source folder.
        fmt: its format.
        check: ``task`` and ``env``, as :func:`load_demonstrations` takes them.
    """
    path = Path(path)
    with contextlib.ExitStack() as stack:
        scratch = None if cache_dir(CACHE_PART) is not None else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        folder = converted_folder(path, fmt, scratch=scratch)
        try:
            return load_demonstrations(folder, format="native", **check)
        except DatasetError as err:
            # Name the source the user gave, and where its converted form lies.
            raise DatasetError(f"{fmt} dataset {path} (converted to {folder}): {err}") from None


def _rounds_root(path: Path) -> Path | None:
    for root in (path / "interactive", path):
        if (root / "rounds").is_dir():
            return root
    return None


def read_project_dataset(path: str | Path) -> DemoDataset:
    """A project dataset: a demonstrations folder, or an interactive run folder's aggregated rounds.

    A run folder (``<run>`` or ``<run>/interactive``) gives the rounds its committed state
    (``state.pt``) counts, or every round folder when it has none, checked as datasets
    are; their episode ids renumbered densely in order.

    Raises:
        FileNotFoundError: ``path`` is neither.
        DatasetError: a damaged dataset or round folder.
    """
    path = Path(path)
    root = _rounds_root(path)
    if root is None:
        return load_demonstrations(path, format="native")
    state_file = root / "state.pt"
    if state_file.is_file():
        count = int(load_torch_file(state_file, what="interactive run state")["round"])
    else:
        count = 0
        while (root / "rounds" / f"round_{count:03d}").is_dir():
            count += 1
    parts, metadata = [], None
    for i in range(count):
        folder = root / "rounds" / f"round_{i:03d}"
        try:
            meta = read_metadata(folder, required=("format_version", "round", "episodes", "transitions"))
        except FileNotFoundError:
            raise DatasetError(f"round folder {folder} is missing or incomplete (no {METADATA_FILE})") from None
        metadata = metadata or meta
        if meta["transitions"]:
            parts.append(read_transitions(folder, meta, first_episode=None))
    if not parts:
        raise DatasetError(f"run folder {path} holds no labelled transitions in {root / 'rounds'}")
    data = torch.cat(parts) if len(parts) > 1 else parts[0]
    _, dense = torch.unique(data.get(keys.EPISODE), return_inverse=True)
    data.set(keys.EPISODE, dense)
    keep = {k: v for k, v in metadata.items() if k not in ("round", "tensors", "transitions", "episodes")}
    return DemoDataset(data, {**keep, "rounds": count, "episodes": int(dense.max()) + 1,
                              "transitions": data.shape[0]})


def _fps(task: str) -> float:
    from torchrl_il.envs import get_task

    spec = get_task(task)
    if spec.backend == "torchrl":  # its control_rate where stated, else LeRobot's usual 30 frames a second
        return spec.control_rate or 30.0
    return 1.0 / (spec.builder(0).control_timestep() * spec.action_repeat)


def export_dataset(src: str | Path, fmt: Literal["minari", "lerobot"], out: str | Path) -> Path:
    """Writes the project dataset ``src`` as a Minari dataset or a LeRobot v3 folder ``out``.

    Args:
        src: a demonstrations folder or an interactive run folder (its rounds).
        fmt: ``"minari"`` (``out`` is ``<root>/<name>-v<version>``) or ``"lerobot"``.
        out: the folder to create.

    Returns:
        ``out``.

    Raises:
        ValueError: an unknown format, or a Minari ``out`` not named by a dataset id.
        FileExistsError: ``out`` exists.
        DatasetError: ``src`` is damaged.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"--format {fmt!r} is not one of {', '.join(EXPORT_FORMATS)}")
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} already exists; remove it or choose another --out")
    dataset = read_project_dataset(src)
    columns = step_columns(dataset.data)
    metadata = {k: v for k, v in dataset.metadata.items()
                if k in ("task", "expert", "algo", "specs", "episodes", "transitions", "rounds", "seed",
                         "library_version", "return_mean", "reference_scores")}
    metadata["source"] = str(src)
    if fmt == "minari":
        return write_minari(columns, out, metadata=metadata)
    return write_lerobot(columns, out, metadata=metadata, fps=_fps(dataset.metadata["task"]))
