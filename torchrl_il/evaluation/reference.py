"""Reference evaluations cached on disk: the expert's and the random policy's returns.

Every run normalizes its return between the expert's and a uniformly random
policy's on its evaluation seeds. Both are deterministic for a given task, expert
(kind and settings), policy seed, evaluation seeds, episode count and versions of
the library and the simulator, so a sweep needs them once per such key, not once
per job. :class:`ReferenceCache` keeps each as a small JSON file named by the hash
of its key, under ``<cache folder>/references`` (:mod:`torchrl_il.cache`).

An entry is used only when it reads back as what was written: valid JSON whose key
equals the one asked for, with finite returns of the right count. Anything else
(a truncated or edited file, another key under the same name) is refused with one
warning line and recomputed, and the fresh result replaces it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from torchrl_il.cache import cache_dir
from torchrl_il.evaluation.evaluate import EvalResult
from torchrl_il.io import atomic_write_json

__all__ = ["ReferenceCache"]

log = logging.getLogger(__name__)

_FIELDS = {f.name for f in fields(EvalResult)}


class ReferenceCache:
    """Evaluation results kept on disk by key.

    Args:
        root: the folder of the entries; ``None`` computes every time (caching off).

    Attributes:
        hits: entries read back; ``misses``: entries computed.

    Example:
        >>> import tempfile
        >>> cache = ReferenceCache(tempfile.mkdtemp())
        >>> compute = lambda: EvalResult(return_mean=1.0, return_std=0.0, episodes=1, returns=[1.0])
        >>> cache.evaluate({"task": "t", "policy": "expert"}, compute).return_mean
        1.0
        >>> cache.evaluate({"task": "t", "policy": "expert"}, compute) is not None, cache.hits
        (True, 1)
    """

    def __init__(self, root: str | Path | None) -> None:
        self.root = None if root is None else Path(root)
        self.hits = 0
        self.misses = 0

    @classmethod
    def default(cls) -> ReferenceCache:
        """The cache under the library's cache folder (none when ``TORCHRL_IL_CACHE=off``)."""
        return cls(cache_dir("references"))

    @staticmethod
    def digest(key: dict[str, Any]) -> str:
        """The file name of a key: the SHA-256 of its canonical JSON."""
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()

    def path(self, key: dict[str, Any]) -> Path | None:
        """Where the entry of ``key`` lives, ``None`` with caching off."""
        return None if self.root is None else self.root / f"{self.digest(key)}.json"

    def evaluate(self, key: dict[str, Any], compute: Callable[[], EvalResult]) -> EvalResult:
        """The cached result of ``key``, or ``compute()`` stored under it."""
        result = self.lookup(key)
        if result is None:
            result = compute()
            self.store(key, result)
        return result

    def lookup(self, key: dict[str, Any]) -> EvalResult | None:
        """The cached result of ``key``; ``None`` where there is none (or it was refused)."""
        path = self.path(key)
        if path is not None and path.exists():
            result = self._read(path, key)
            if result is not None:
                self.hits += 1
                return result
        return None

    def store(self, key: dict[str, Any], result: EvalResult) -> None:
        """Keeps ``result`` under ``key`` (a computed result: counted as a miss)."""
        self.misses += 1
        path = self.path(key)
        if path is not None:
            try:
                atomic_write_json({"key": key, "result": asdict(result)}, path)
            except OSError as err:  # a cache that cannot be written only costs time
                log.warning("reference cache %s not written (%s); caching skipped", path, err.strerror or err)

    @staticmethod
    def _read(path: Path, key: dict[str, Any]) -> EvalResult | None:
        try:
            entry = json.loads(path.read_text())
            if entry["key"] != json.loads(json.dumps(key)):
                raise ValueError("it holds another key")
            result = entry["result"]
            if set(result) != _FIELDS:
                raise ValueError("its fields differ from an evaluation's")
            returns = result["returns"]
            if (not isinstance(returns, list) or len(returns) != result["episodes"]
                    or not all(isinstance(r, (int, float)) and math.isfinite(r) for r in returns)):
                raise ValueError("its returns are not the episodes' finite returns")
            return EvalResult(**result)
        except (OSError, ValueError, KeyError, TypeError) as err:
            log.warning("reference cache entry %s refused (%s); recomputing it", path, err)
            return None
