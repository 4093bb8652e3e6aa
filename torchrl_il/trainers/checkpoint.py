"""One checkpoint scheme for every trainer: plain state dicts in a torch file, metadata in JSON.

A checkpoint ``NAME.pt`` is ``torch.save`` of a dict of state dicts, tensors and plain
numbers only, so that :func:`torchrl_il.io.load_torch_file` reads it with
``weights_only=True`` and nothing loaded runs code. What describes it (which trainer
wrote it, the step, counters, settings, the evaluation history) is ``NAME.json``, strict
JSON beside it. Folders that belong to the checkpoint (SAC's replay buffer, as checked
tensor files) lie beside it too.

A kill at any moment leaves a checkpoint whose companions are its own: the metadata and
the folders are written complete under pending names (``NAME.json.next``,
``FOLDER.next``), then the torch file, then the pending ones are renamed into place.
Each companion carries the step of its checkpoint; :func:`find_companion` picks the one
taken at the checkpoint's step and :func:`settle_companion` finishes a rename that a kill
interrupted. BC trainers, SAC and GAIL, and each round's policy of an interactive run
are written by :func:`save_checkpoint`; an interactive run's state (its
:class:`~torchrl_il.data.RoundStore` commit) holds the trainer's
:meth:`~torchrl_il.trainers.BCTrainer.state_dict`, the same plain state dicts.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torchrl_il.io import CheckpointError, atomic_torch_save, atomic_write_json, load_torch_file

__all__ = [
    "CHECKPOINT_FORMAT",
    "find_companion",
    "load_checkpoint",
    "load_metadata",
    "metadata_path",
    "none_to_nan",
    "pending_path",
    "save_checkpoint",
    "settle_companion",
]

#: The version of the metadata's layout, recorded as ``format_version``.
CHECKPOINT_FORMAT = 1


def metadata_path(path: str | Path) -> Path:
    """``NAME.json``, the metadata of checkpoint ``NAME.pt``."""
    return Path(path).with_suffix(".json")


def pending_path(path: str | Path) -> Path:
    """Where a companion of a checkpoint is written before it is renamed to ``path``."""
    path = Path(path)
    return path.with_name(path.name + ".next")


def settle_companion(found: Path, target: Path) -> None:
    """Renames the complete companion ``found`` to ``target`` (a no-op when they are one)."""
    if found == target:
        return
    if target.is_dir() and not target.is_symlink():
        shutil.rmtree(target)
    os.replace(found, target)


def find_companion(
    target: Path, step: int, stamp: Callable[[Path], Any], *, checkpoint: Path, what: str, error=CheckpointError
) -> Path:
    """The companion of the checkpoint taken at ``step``: ``target`` or its pending twin.

    Args:
        target: the companion's own name (a file or folder).
        step: the checkpoint's step.
        stamp: reads the step a candidate was taken at (``None`` when it records none).
        checkpoint: the checkpoint's torch file, for the message.
        what: what the companion is, for the message.
        error: the exception class raised when neither was taken at ``step``.

    Raises:
        error: no candidate was taken at ``step``; the message lists the steps found.
    """
    found = []
    for candidate in (target, pending_path(target)):
        if candidate.exists():
            taken = stamp(candidate)
            if taken is not None:
                found.append(taken)
            if taken == step:
                return candidate
    raise error(f"no {what} beside {checkpoint} was taken at its step {step} "
                f"(found steps {found or 'none'}); the checkpoint cannot be resumed")


def save_checkpoint(
    path: str | Path,
    state: Mapping[str, Any],
    *,
    step: int | None = None,
    metadata: Mapping[str, Any] | None = None,
    folders: Mapping[str, Callable[[Path], None]] | None = None,
) -> Path:
    """Writes checkpoint ``path``: its state dicts, and its metadata and folders beside it.

    Args:
        path: the torch file (``NAME.pt``).
        state: state dicts, tensors and plain numbers only (refused on load otherwise).
        step: the step the checkpoint is taken at, recorded in the metadata (and by
            each folder's writer in its own metadata).
        metadata: strict JSON (NaN and inf become ``null``), written to ``NAME.json``
            with ``format_version`` and ``step``; ``None`` writes no metadata file.
        folders: ``name -> write(folder)``: each writes a complete folder, which ends up
            as ``path.parent / name``.

    Returns:
        ``path``.

    Example:
        >>> import tempfile, torch
        >>> from pathlib import Path
        >>> path = Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> _ = save_checkpoint(path, {"policy": {"w": torch.ones(2)}, "step": 3}, step=3,
        ...                     metadata={"kind": "example"})
        >>> state, meta = load_checkpoint(path, what="checkpoint")
        >>> state["policy"]["w"], meta["kind"], meta["step"]
        (tensor([1., 1.]), 'example', 3)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if metadata is not None:
        target = metadata_path(path)
        atomic_write_json({"format_version": CHECKPOINT_FORMAT, "step": step, **metadata}, pending_path(target))
        written.append(target)
    for name, write in (folders or {}).items():
        target = path.parent / name
        write(pending_path(target))
        written.append(target)
    atomic_torch_save(state, path)
    for target in written:
        settle_companion(pending_path(target), target)
    return path


def _metadata_step(path: Path):
    try:
        return json.loads(path.read_bytes()).get("step")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return None


def load_metadata(path: str | Path, step: int, *, what: str) -> dict:
    """The metadata of checkpoint ``path`` taken at ``step`` (finishing an interrupted rename).

    Raises:
        CheckpointError: no metadata beside ``path`` was taken at ``step``.
    """
    path = Path(path)
    target = metadata_path(path)
    found = find_companion(target, step, _metadata_step, checkpoint=path, what=f"{what} metadata")
    meta = json.loads(found.read_bytes())
    settle_companion(found, target)
    return meta


def load_checkpoint(
    path: str | Path, *, what: str, step_key: str = "step", with_metadata: bool = True
) -> tuple[dict, dict | None]:
    """Reads checkpoint ``path`` (weights only) and the metadata taken at its step.

    Args:
        path: the torch file.
        what: what the checkpoint is, for messages (``"SAC checkpoint"``).
        step_key: the entry of the state that holds its step.
        with_metadata: also read ``NAME.json``; otherwise the metadata is ``None``.

    Raises:
        CheckpointError: the file cannot be read safely, is not a dict holding
            ``step_key``, or has no metadata of its step.
    """
    path = Path(path)
    state = load_torch_file(path, what=what)
    if not isinstance(state, dict) or (with_metadata and step_key not in state):
        raise CheckpointError(f"{what} {path} holds no {step_key!r} entry")
    if not with_metadata:
        return state, None
    return state, load_metadata(path, int(state[step_key]), what=what)


def none_to_nan(record: Mapping[str, Any]) -> dict:
    """A record of numbers as written to JSON, with ``null`` (a NaN or inf) read back as NaN."""
    return {k: math.nan if v is None else v for k, v in record.items()}
