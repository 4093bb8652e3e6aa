"""Tensors on disk as raw files and a JSON table: nothing read back can run code or change a file.

A flat TensorDict (nested keys such as ``("next", "reward")`` allowed) is written as
one raw, C-ordered file per tensor, ``<dotted.key>.memmap``, and described by a
table the caller keeps in its JSON metadata: per tensor its key, file, shape,
dtype, size in bytes and an XXH3-128 checksum of its bytes.

Reading opens each file read-only, compares its size with ``shape * itemsize``
before reading a byte, reads it into a fresh tensor (no memory map: a file on disk
is never extended or written) and verifies the checksum. Any disagreement is a
:class:`DatasetError` in one line naming the file, the key and the cause.

Folders written by earlier versions (TorchRL's ``ReplayBuffer.dumps`` layout over
tensordict's memory-mapped storage) are read by :func:`read_tensordict_storage`
from their ``.memmap`` files and ``meta.json`` JSON alone; their pickles
(``prefetch.pkl``, a non-tensor field's ``pickle.pkl``) are never opened.

Folders are written by :func:`atomic_folder`: into a temporary sibling
``.NAME.XXXXXXXX`` renamed into place, so a folder that exists is complete; the
leftover of a write that was killed is removed by the next write to the same target.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import torch
import xxhash
from tensordict import TensorDict, TensorDictBase

from torchrl_il.io import user_mode

__all__ = [
    "DatasetError",
    "atomic_folder",
    "read_json",
    "read_tensor_table",
    "read_tensordict_storage",
    "remove_stale_temporaries",
    "write_tensor_table",
]

TENSOR_SUFFIX = ".memmap"

#: The dtypes a tensor file may hold, by the name the table records.
DTYPES: dict[str, torch.dtype] = {
    str(d).removeprefix("torch."): d
    for d in (torch.float16, torch.bfloat16, torch.float32, torch.float64, torch.uint8, torch.int8,
              torch.int16, torch.int32, torch.int64, torch.bool)
}

TABLE_FIELDS = ("key", "file", "shape", "dtype", "bytes", "xxh3_128")

# The names tempfile.mkdtemp gives a ``.NAME.`` prefix: eight characters of this alphabet.
_TEMP_SUFFIX = re.compile(r"[a-z0-9_]{8}")


class DatasetError(ValueError):
    """A data folder is incomplete, corrupt or inconsistent with its metadata."""


def _dotted(key: tuple[str, ...]) -> str:
    return ".".join(key)


def _as_bytes(tensor: torch.Tensor):
    """A zero-copy byte view of a contiguous CPU tensor (any dtype)."""
    return tensor.reshape(-1).view(torch.uint8).numpy()


def _checksum(tensor: torch.Tensor) -> str:
    return xxhash.xxh3_128_hexdigest(_as_bytes(tensor))


def remove_stale_temporaries(path: str | Path) -> list[Path]:
    """Removes the ``.NAME.XXXXXXXX`` folders a killed :func:`atomic_folder` write left beside ``path``.

    Returns:
        The folders removed.
    """
    path = Path(path)
    prefix = f".{path.name}."
    removed = []
    if not path.parent.is_dir():
        return removed
    for candidate in path.parent.iterdir():
        name = candidate.name
        if (name.startswith(prefix) and _TEMP_SUFFIX.fullmatch(name[len(prefix):])
                and candidate.is_dir() and not candidate.is_symlink()):
            shutil.rmtree(candidate, ignore_errors=True)
            removed.append(candidate)
    return removed


@contextlib.contextmanager
def atomic_folder(path: str | Path, *, replace: bool = False) -> Iterator[Path]:
    """Yields a temporary folder that is renamed to ``path`` when the block ends without error.

    Args:
        path: the folder to create.
        replace: remove an existing ``path`` first; otherwise an existing one is refused.

    Raises:
        FileExistsError: ``path`` exists and ``replace`` is false.
    """
    path = Path(path)
    if path.exists() and not replace:
        raise FileExistsError(f"folder {path} already exists; remove it or choose another")
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        # mkdtemp makes the folder 0700; give it the mode any new folder of the user's gets.
        tmp.chmod(user_mode(0o777))
        yield tmp
        if path.exists() and replace:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_tensor_table(data: TensorDictBase, folder: str | Path, *, checksum: bool = True) -> list[dict]:
    """Writes each tensor of ``data`` as a raw C-ordered file in ``folder``.

    Args:
        data: a TensorDict of tensors (nested TensorDicts allowed, no non-tensor entries).
        folder: where the files go (created if missing).
        checksum: record each file's XXH3-128 checksum (``None`` otherwise).

    Returns:
        The table to keep in the caller's metadata: one entry per tensor with
        ``key`` (a list of names), ``file``, ``shape``, ``dtype``, ``bytes``, ``xxh3_128``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    table = []
    for key in sorted(data.keys(include_nested=True, leaves_only=True), key=lambda k: _dotted(_as_tuple(k))):
        key = _as_tuple(key)
        tensor = data.get(key)
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"entry {_dotted(key)} is not a tensor ({type(tensor).__name__})")
        dtype = str(tensor.dtype).removeprefix("torch.")
        if dtype not in DTYPES:
            raise TypeError(f"entry {_dotted(key)} has dtype {dtype}, not one of {', '.join(DTYPES)}")
        tensor = tensor.detach().cpu().contiguous()
        name = _dotted(key) + TENSOR_SUFFIX
        with open(folder / name, "wb") as f:
            f.write(_as_bytes(tensor))
        table.append({
            "key": list(key),
            "file": name,
            "shape": list(tensor.shape),
            "dtype": dtype,
            "bytes": tensor.numel() * tensor.element_size(),
            "xxh3_128": _checksum(tensor) if checksum else None,
        })
    return table


def _as_tuple(key) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def read_json(path: str | Path, *, what: str) -> dict:
    """Reads a JSON object, refusing a missing, unreadable or non-object file in one line."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{what} {path} is missing")
    try:
        obj = json.loads(path.read_bytes())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{what} {path} is not valid JSON ({str(err).splitlines()[0]})") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"{what} {path} is not a JSON object")
    return obj


def _read_file(file: Path, key: str, shape: list[int], dtype: torch.dtype, expected: str | None) -> torch.Tensor:
    """One tensor file, read-only, into a fresh tensor; size checked first, checksum after."""
    numel = math.prod(shape)
    size = numel * torch.empty((), dtype=dtype).element_size()
    try:
        f = open(file, "rb")  # noqa: SIM115 - closed below, the size is taken from the open file
    except FileNotFoundError:
        raise DatasetError(f"tensor file {file} (key {key}) is missing") from None
    except OSError as err:
        raise DatasetError(f"tensor file {file} (key {key}) cannot be read: {err.strerror}") from None
    with f:
        actual = os.fstat(f.fileno()).st_size
        if actual != size:
            cause = "truncated" if actual < size else "oversized"
            raise DatasetError(
                f"tensor file {file} (key {key}) is {cause}: {actual} bytes, "
                f"shape {shape} of {str(dtype).removeprefix('torch.')} needs {size}"
            )
        tensor = torch.empty(numel, dtype=dtype)
        if numel:
            read = f.readinto(_as_bytes(tensor))
            if read != size:
                raise DatasetError(f"tensor file {file} (key {key}) is truncated: read {read} of {size} bytes")
    if expected is not None and _checksum(tensor) != expected:
        raise DatasetError(f"tensor file {file} (key {key}) fails its checksum: its bytes changed since it was written")
    return tensor.reshape(shape)


def _table_entry(entry, where: str, index: int) -> tuple[tuple[str, ...], str, list[int], torch.dtype, str | None]:
    """Validates one table entry; returns ``(key, file, shape, dtype, checksum)``."""
    if not isinstance(entry, dict):
        raise DatasetError(f"{where}: tensor table entry {index} is not an object")
    missing = [f for f in TABLE_FIELDS if f not in entry]
    extra = sorted(set(entry) - set(TABLE_FIELDS))
    if missing or extra:
        what = f"lacks {', '.join(missing)}" if missing else f"has unknown fields {', '.join(extra)}"
        raise DatasetError(f"{where}: tensor table entry {index} {what}")
    key, name, shape, dtype, size, digest = (entry[f] for f in TABLE_FIELDS)
    if not (isinstance(key, list) and key and all(isinstance(k, str) and k for k in key)):
        raise DatasetError(f"{where}: tensor table entry {index} has an invalid key {key!r}")
    dotted = _dotted(key)
    if not isinstance(name, str) or "/" in name or "\\" in name or name in ("", ".", "..") \
            or not name.endswith(TENSOR_SUFFIX):
        raise DatasetError(f"{where}: key {dotted} names an invalid file {name!r}")
    if not (isinstance(shape, list) and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                            for s in shape)):
        raise DatasetError(f"{where}: key {dotted} has an invalid shape {shape!r}")
    if dtype not in DTYPES:
        raise DatasetError(f"{where}: key {dotted} has dtype {dtype!r}, not one of {', '.join(DTYPES)}")
    itemsize = torch.empty((), dtype=DTYPES[dtype]).element_size()
    if size != math.prod(shape) * itemsize:
        raise DatasetError(f"{where}: key {dotted} records {size!r} bytes, shape {shape} of {dtype} "
                           f"needs {math.prod(shape) * itemsize}")
    if digest is not None and not (isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{32}", digest)):
        raise DatasetError(f"{where}: key {dotted} has an invalid checksum {digest!r}")
    return tuple(key), name, shape, DTYPES[dtype], digest


def read_tensor_table(folder: str | Path, table, *, length: int, where: str) -> TensorDict:
    """Reads the tensors a :func:`write_tensor_table` table describes.

    Args:
        folder: the folder of the tensor files.
        table: the table from the metadata.
        length: the number of rows every tensor must have (the TensorDict's batch size).
        where: the metadata file, for messages.

    Raises:
        DatasetError: the table is malformed, a file is missing, truncated, oversized
            or fails its checksum, a tensor has another number of rows, or the folder
            holds a tensor file the table does not list.
    """
    folder = Path(folder)
    if not isinstance(table, list) or not table:
        raise DatasetError(f"{where}: the tensor table is missing, empty or not a list")
    entries = [_table_entry(entry, where, i) for i, entry in enumerate(table)]
    files = [name for _, name, *_ in entries]
    if len(set(files)) != len(files) or len({k for k, *_ in entries}) != len(entries):
        raise DatasetError(f"{where}: the tensor table lists a key or file twice")
    if folder.is_dir():
        extra = sorted(p.name for p in folder.iterdir() if p.name not in files)
        if extra:
            raise DatasetError(f"{folder} holds files its table in {where} does not list: {', '.join(extra)}")
    for key, _, shape, _, _ in entries:
        if not shape or shape[0] != length:
            raise DatasetError(f"{where}: key {_dotted(key)} has {shape[0] if shape else 0} rows, "
                               f"the metadata says {length} transitions")
    out = TensorDict(batch_size=[length])
    for key, name, shape, dtype, digest in entries:
        out.set(key, _read_file(folder / name, _dotted(key), shape, dtype, digest))
    return out


def read_tensordict_storage(folder: str | Path, *, length: int | None = None,
                            skip: tuple[str, ...] = ()) -> TensorDict:
    """Reads a tensordict memory-mapped folder (``meta.json`` + ``*.memmap``) from JSON and raw files only.

    Every entry ``meta.json`` lists must be a tensor or a nested TensorDict; a
    non-tensor entry (whose data tensordict keeps in a pickle) is refused unread.

    Args:
        folder: the storage folder (TorchRL's ``buffer/storage``).
        length: keep the first ``length`` rows (a storage may be larger than its content).
        skip: top-level entries not to return (TorchRL's ``"index"``).

    Raises:
        DatasetError: a ``meta.json`` is missing or malformed, an entry is not a
            tensor, or a file is missing, truncated or oversized.
    """
    folder = Path(folder)
    data = _read_storage_level(folder, (), skip)
    if length is not None:
        if length > data.shape[0]:
            raise DatasetError(f"{folder / 'meta.json'} holds {data.shape[0]} rows, the metadata says {length}")
        data = data[:length]
    return data


def _read_storage_level(folder: Path, prefix: tuple[str, ...], skip: tuple[str, ...]) -> TensorDict:
    meta_file = folder / "meta.json"
    meta = read_json(meta_file, what="storage metadata")
    if meta.get("_type") != "<class 'tensordict._td.TensorDict'>":
        raise DatasetError(f"storage metadata {meta_file} describes {meta.get('_type')!r}, not a TensorDict "
                           f"(refused unread)")
    batch = meta.get("shape")
    if not (isinstance(batch, list) and len(batch) == 1 and isinstance(batch[0], int) and batch[0] >= 0):
        raise DatasetError(f"storage metadata {meta_file} has an invalid batch shape {batch!r}")
    out = TensorDict(batch_size=batch)
    for name, entry in meta.items():
        if name in ("shape", "device", "_type") or (not prefix and name in skip):
            continue
        key = _dotted((*prefix, name))
        if "/" in name or name in ("", ".", ".."):
            raise DatasetError(f"storage metadata {meta_file} names an invalid entry {name!r}")
        if not isinstance(entry, dict):
            raise DatasetError(f"storage metadata {meta_file}: entry {key} is not an object")
        if entry.get("type") == "TensorDict" and set(entry) == {"type"}:
            out.set(name, _read_storage_level(folder / name, (*prefix, name), skip))
            continue
        if "type" in entry or entry.get("is_nested"):
            kind = entry.get("type", "nested tensor")
            raise DatasetError(f"storage metadata {meta_file}: entry {key} is a {kind}, not a tensor "
                               f"(non-tensor entries are refused unread)")
        shape, dtype = entry.get("shape"), str(entry.get("dtype", "")).removeprefix("torch.")
        if not (isinstance(shape, list) and shape and shape[0] == batch[0]
                and all(isinstance(s, int) and s >= 0 for s in shape)):
            raise DatasetError(f"storage metadata {meta_file}: entry {key} has an invalid shape {shape!r}")
        if dtype not in DTYPES:
            raise DatasetError(f"storage metadata {meta_file}: entry {key} has dtype {entry.get('dtype')!r}, "
                               f"not one of {', '.join(DTYPES)}")
        out.set(name, _read_file(folder / f"{name}{TENSOR_SUFFIX}", key, shape, DTYPES[dtype], None))
    return out
