"""Atomic writes: a file is either complete or absent, never half-written."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import torch

__all__ = ["atomic_torch_save", "atomic_write_json", "write_doc_section"]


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
