"""Files the library writes and reads: atomic writes, strict JSON, torch files read as weights only.

A file is either complete or absent, never half-written (a temporary file renamed
into place), and is created with the user's umask like any other file. Nothing
read back can run code: torch files are read with ``weights_only=True``, and a file
that is not plain tensors, numbers and strings is refused in one line.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "CheckpointError",
    "atomic_torch_save",
    "atomic_write_json",
    "json_safe",
    "load_torch_file",
    "read_doc_section",
    "user_mode",
    "write_benchmark_section",
    "write_doc_section",
]


class CheckpointError(ValueError):
    """A torch file is missing, corrupt, or holds something other than plain tensors and numbers."""


def user_mode(mode: int = 0o666) -> int:
    """``mode`` less the user's umask: the mode a new file (``0o666``) or folder (``0o777``) gets."""
    return mode & ~_umask()


def _umask() -> int:
    # os.umask can only be read by setting it; set it straight back.
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _atomic(path: str | Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        # mkstemp creates the file 0600; give it the mode any new file of the user's gets.
        os.fchmod(fd, user_mode(0o666))
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy and torch scalars as Python numbers, and NaN or inf as ``None``.

    Raises:
        TypeError: ``obj`` holds something JSON cannot carry.
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, torch.Tensor) and obj.numel() == 1:
        obj = obj.item()
    elif hasattr(obj, "item") and hasattr(obj, "dtype") and getattr(obj, "shape", None) == ():  # numpy scalar
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def atomic_write_json(obj, path: str | Path) -> Path:
    """Writes ``obj`` as strict JSON (``null`` for NaN or inf) to a temporary file, then renames it into place."""
    data = json.dumps(json_safe(obj), indent=2, allow_nan=False).encode()
    return _atomic(path, lambda f: f.write(data))


def atomic_torch_save(obj, path: str | Path) -> Path:
    """``torch.save`` to a temporary file, then renames it into place."""
    return _atomic(path, lambda f: torch.save(obj, f))


def load_torch_file(path: str | Path, *, what: str = "checkpoint") -> Any:
    """Reads a file written by ``torch.save`` with ``weights_only=True``: tensors, numbers, strings only.

    Args:
        path: the file.
        what: what the file is, for the message (``"checkpoint"``, ``"expert"``, ...).

    Raises:
        CheckpointError: the file is missing, not a torch file, or holds anything
            else (a pickled object is refused before any of its code can run).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{what} {path} does not exist or is not a file")
    try:
        with warnings.catch_warnings():
            # Bytes that open like a pickle of another protocol make the weights-only reader
            # warn before it refuses them; the refusal below is what the user can act on.
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            return torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001 - any parse failure of a received file is one refusal
        if "Weights only load failed" in str(err) or "Unsupported global" in str(err):
            reason = "it holds objects other than tensors and numbers (refused unread)"
        else:
            detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            reason = f"it is not a file written by torch.save ({detail})"
        raise CheckpointError(f"{what} {path} cannot be read safely: {reason}") from None


def read_doc_section(path: str | Path, name: str) -> str:
    """The text between ``<!-- name -->`` and ``<!-- /name -->`` in a page (``""`` if it has none)."""
    text = Path(path).read_text()
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if begin not in text or end not in text:
        return ""
    return text.split(begin, 1)[1].split(end, 1)[0]


def write_doc_section(path: str | Path, name: str, body: str) -> Path:
    """Replaces the text between ``<!-- name -->`` and ``<!-- /name -->`` in a page, atomically.

    The section is appended when the page has no such markers yet, so one page can
    hold several generated sections, each rewritten by its own script.
    """
    path = Path(path)
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    text = path.read_text() if path.exists() else ""
    block = f"{begin}\n{body.rstrip()}\n{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip() + ("\n\n" if text else "") + block + "\n"
    data = text.encode()
    return _atomic(path, lambda f: f.write(data))


def write_benchmark_section(path: str | Path, name: str, title: str, command: str, lines: list[str]) -> Path:
    """Writes a benchmark's output as section ``name`` of a page: its title, the command that
    printed it, the lines, and the cores and load it ran under (:func:`write_doc_section`)."""
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    body = "\n".join([f"## {title}", "", "```", f"$ {command}", *lines, "```", "",
                      f"nproc: {os.cpu_count()}, load average after: {load}"])
    return write_doc_section(path, name, body)
