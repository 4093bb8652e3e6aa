"""Reads back what a wandb run recorded in its ``run-*.wandb`` file.

The file is a LevelDB-style log of ``wandb.proto.wandb_internal_pb2.Record``
messages: a 7-byte header (``:W&B``, magic, version), then 32 KiB blocks of
chunks, each with a CRC-32, a length and a type that says whether the chunk
is a whole record or its first, middle or last part. wandb 0.31 writes and
reads it only in its Go core, so the framing is decoded here and the records
with wandb's own protobuf classes.
"""

from __future__ import annotations

import json
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from wandb.proto import wandb_internal_pb2

_HEADER = struct.Struct("<4sHB")
_HEADER_IDENT = b":W&B"
_HEADER_MAGIC = 0xBEE1
_HEADER_VERSION = 0
_CHUNK_HEADER = struct.Struct("<IHB")
_BLOCK_LEN = 32768
# Chunk types; 3 is a middle part, which is only appended.
_FULL, _FIRST, _LAST = 1, 2, 4


@dataclass(frozen=True)
class WandbRunInfo:
    """What identifies a run and how it was configured.

    Attributes:
        run_id: The wandb run id.
        name: The run's display name.
        project: The wandb project.
        group: The wandb group, ``""`` when none.
        tags: The run's tags.
        config: The run configuration, with every later update applied.
    """

    run_id: str
    name: str
    project: str
    group: str
    tags: tuple[str, ...]
    config: dict[str, Any] = field(default_factory=dict)


def read_wandb_run(path: str | Path) -> list[dict[str, Any]]:
    """Returns the history rows of a run, in the order they were logged.

    Args:
        path: A ``run-*.wandb`` file, the run folder holding it, or a folder
            with a ``wandb/`` folder of runs (the latest run is read).

    Returns:
        One dict per ``wandb.log`` call, metric name to decoded value,
        including wandb's ``_step``, ``_runtime`` and ``_timestamp``.

    Example:
        >>> rows = read_wandb_run("outputs/bc")  # doctest: +SKIP
        >>> [(row["train/step"], row["train/loss"]) for row in rows if "train/loss" in row]  # doctest: +SKIP
        [(0, 0.71), (100, 0.42)]
    """
    return [
        {_item_key(item): json.loads(item.value_json) for item in record.history.item}
        for record in _records(_run_file(path))
        if record.HasField("history")
    ]


def read_wandb_run_info(path: str | Path) -> WandbRunInfo:
    """Returns the id, name, group, tags and config recorded in a run.

    Args:
        path: As for :func:`read_wandb_run`.

    Returns:
        The run's :class:`WandbRunInfo`; ``config`` leaves out wandb's own
        ``_wandb`` entry.

    Raises:
        ValueError: If the file holds no run record.

    Example:
        >>> info = read_wandb_run_info("outputs/bc")  # doctest: +SKIP
        >>> info.group, info.tags, info.config["algo"]["lr"]  # doctest: +SKIP
        ('bc', ('smoke',), 0.0003)
    """
    run = None
    config: dict[str, Any] = {}
    for record in _records(_run_file(path)):
        if record.HasField("run"):
            run = record.run
            _apply_config(config, run.config)
        elif record.HasField("config"):
            _apply_config(config, record.config)
    if run is None:
        raise ValueError(f"{path} holds no wandb run record")
    config.pop("_wandb", None)
    return WandbRunInfo(
        run_id=run.run_id,
        name=run.display_name,
        project=run.project,
        group=run.run_group,
        tags=tuple(run.tags),
        config=config,
    )


def wait_for_wandb_run(path: str | Path, *, timeout_s: float = 30.0) -> None:
    """Waits until a finished run's file holds all of the run.

    ``wandb.Run.finish`` returns before wandb's service has written the
    run's file; the file is complete once its last record is the run's exit.

    Args:
        path: The run's ``run-*.wandb`` file.
        timeout_s: How long to wait.

    Raises:
        TimeoutError: If the file is not complete within ``timeout_s``.

    Example:
        >>> run.finish()  # doctest: +SKIP
        >>> wait_for_wandb_run(run.settings.sync_file)  # doctest: +SKIP
    """
    from wandb.proto import wandb_internal_pb2

    path = Path(path)
    deadline = time.monotonic() + timeout_s
    while True:
        last = None
        if path.exists():
            for last in _record_bytes(path):
                pass
        if last is not None and wandb_internal_pb2.Record.FromString(last).HasField("exit"):
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} was not complete {timeout_s} s after its run finished")
        time.sleep(0.01)


def _run_file(path: str | Path) -> Path:
    path = Path(path)
    if path.is_file():
        return path
    candidates = [
        *path.glob("run-*.wandb"),
        *path.glob("*/run-*.wandb"),
        *path.glob("wandb/*/run-*.wandb"),
    ]
    if not candidates:
        raise FileNotFoundError(f"No run-*.wandb file in {path}, {path}/*/ or {path}/wandb/*/")
    return max(candidates, key=lambda candidate: candidate.stat().st_mtime_ns)


def _records(path: Path) -> Iterator[wandb_internal_pb2.Record]:
    # Imported here so that importing the package does not import wandb.
    from wandb.proto import wandb_internal_pb2

    for data in _record_bytes(path):
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        yield record


def _record_bytes(path: Path) -> Iterator[bytes]:
    data = path.read_bytes()
    if len(data) < _HEADER.size:
        return
    ident, magic, version = _HEADER.unpack_from(data)
    if (ident, magic, version) != (_HEADER_IDENT, _HEADER_MAGIC, _HEADER_VERSION):
        raise ValueError(f"{path} is not a wandb run file (header {data[:_HEADER.size]!r})")
    offset = _HEADER.size
    parts: list[bytes] = []
    while offset + _CHUNK_HEADER.size <= len(data):
        if _BLOCK_LEN - offset % _BLOCK_LEN < _CHUNK_HEADER.size:
            # A chunk header never straddles blocks; the tail of a block is padding.
            offset += _BLOCK_LEN - offset % _BLOCK_LEN
            continue
        checksum, length, chunk_type = _CHUNK_HEADER.unpack_from(data, offset)
        start = offset + _CHUNK_HEADER.size
        chunk = data[start : start + length]
        if len(chunk) < length:
            # The run is still being written, or its process died mid-write.
            return
        if zlib.crc32(chunk, zlib.crc32(bytes([chunk_type]))) != checksum:
            raise ValueError(f"{path} is corrupt at byte {offset}")
        offset = start + length
        if chunk_type in (_FULL, _FIRST):
            parts = []
        parts.append(chunk)
        if chunk_type in (_FULL, _LAST):
            yield b"".join(parts)


def _item_key(item: Any) -> str:
    # wandb stores a flat key such as "train/loss" as a one-element nested key,
    # and a key inside a logged dict as its path, which its UI joins with ".".
    return item.key or ".".join(item.nested_key)


def _apply_config(config: dict[str, Any], record: wandb_internal_pb2.ConfigRecord) -> None:
    for item in record.update:
        *parents, leaf = _config_path(item)
        target = config
        for parent in parents:
            target = target.setdefault(parent, {})
        target[leaf] = json.loads(item.value_json)
    for item in record.remove:
        *parents, leaf = _config_path(item)
        target = config
        for parent in parents:
            target = target.get(parent, {})
        target.pop(leaf, None)


def _config_path(item: wandb_internal_pb2.ConfigItem) -> list[str]:
    return [item.key] if item.key else list(item.nested_key)
