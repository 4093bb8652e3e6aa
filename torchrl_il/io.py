"""Atomic writes: a file is either complete or absent, never half-written."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import torch

__all__ = ["atomic_write_json", "atomic_torch_save"]


def _atomic(path: str | Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(obj, path: str | Path) -> Path:
    """Writes ``obj`` as JSON to a temporary file, then renames it into place."""
    data = json.dumps(obj, indent=2).encode()
    return _atomic(path, lambda f: f.write(data))


def atomic_torch_save(obj, path: str | Path) -> Path:
    """``torch.save`` to a temporary file, then renames it into place."""
    return _atomic(path, lambda f: torch.save(obj, f))
