"""DAgger's aggregated dataset ``D <- D u D_i``, persisted round by round.

An interactive run adds one round of labelled transitions at a time. Each round
is written as its own dataset folder (atomically: a temporary folder renamed into
place) before training on it, and the run's state (rounds finished, per-round
records, trainer and algorithm state) is written after the round, atomically, in
one file. A run killed at any moment therefore finds, on restart, the rounds of
its last committed state and nothing half-written: a round folder left by a round
that did not finish is overwritten when that round is collected again.

Layout of ``root``::

    rounds/round_000/    buffer/ (memory-mapped TensorDict storage) + metadata.json
    rounds/round_001/
    state.pt             {"round": rounds finished, "records": [...], ...}
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from pathlib import Path

import torch
from tensordict import TensorDictBase

from torchrl_il import keys
from torchrl_il.data.demonstrations import METADATA_FILE, DemoDataset, load_demonstrations, save_demonstrations
from torchrl_il.io import atomic_torch_save

__all__ = ["RoundStore"]

STATE_FILE = "state.pt"
LOCK_FILE = "lock"
ROUNDS_DIR = "rounds"


class RoundStore:
    """The rounds of one interactive run on disk.

    Args:
        root: the run's folder for its dataset and state (created if missing).
        metadata: recorded in every round's ``metadata.json`` (task, specs, ...).

    Example:
        >>> store = RoundStore(tmp_path / "dagger")  # doctest: +SKIP
        >>> store.write_round(0, transitions)  # doctest: +SKIP
        >>> store.commit({"round": 1, "records": [...]})  # doctest: +SKIP
    """

    def __init__(self, root: str | Path, *, metadata: dict | None = None) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.metadata = dict(metadata or {})
        # One writer at a time: a second run on the same folder (a restarted sweep
        # while an orphaned worker of the old one still runs) would interleave its
        # rounds with the first's. The lock is the kernel's, so a killed run
        # releases it and can be resumed.
        self._lock = open(self.root / LOCK_FILE, "a")  # noqa: SIM115 - held for the store's life
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise RuntimeError(f"another run is writing {self.root}; stop it or use another run directory") from None

    def close(self) -> None:
        """Releases the folder for another run."""
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()

    def __enter__(self) -> RoundStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def round_path(self, index: int) -> Path:
        return self.root / ROUNDS_DIR / f"round_{index:03d}"

    def load_state(self) -> dict | None:
        """The last committed state, or ``None`` for a fresh run."""
        path = self.root / STATE_FILE
        if not path.is_file():
            return None
        return torch.load(path, weights_only=True)

    def write_round(self, index: int, transitions: TensorDictBase) -> Path:
        """Persists round ``index``'s transitions (replacing a leftover of an unfinished try)."""
        path = self.round_path(index)
        if path.exists():
            shutil.rmtree(path)
        episodes = transitions.get(keys.EPISODE)
        metadata = {
            **self.metadata,
            "round": index,
            "transitions": transitions.shape[0],
            "episodes": int(episodes.unique().numel()) if episodes.numel() else 0,
        }
        if transitions.shape[0] == 0:
            # A round can label nothing (a gate that never fired): its folder records that.
            tmp = path.with_name(f".{path.name}.empty")
            tmp.mkdir(parents=True, exist_ok=True)
            (tmp / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
            os.replace(tmp, path)
            return path
        return save_demonstrations(DemoDataset(transitions, metadata), path)

    def read_rounds(self, count: int) -> list[TensorDictBase]:
        """The transitions of rounds ``0 .. count - 1`` (rounds that labelled nothing left out)."""
        parts = []
        for i in range(count):
            metadata = json.loads((self.round_path(i) / METADATA_FILE).read_text())
            if metadata["transitions"]:
                parts.append(load_demonstrations(self.round_path(i)).data)
        return parts

    def commit(self, state: dict) -> Path:
        """Records that ``state["round"]`` rounds are finished (atomic)."""
        return atomic_torch_save(state, self.root / STATE_FILE)

    def aggregate(self, count: int) -> TensorDictBase:
        """``D_0 u ... u D_{count-1}`` as one flat TensorDict."""
        parts = self.read_rounds(count)
        return torch.cat(parts) if len(parts) > 1 else parts[0]
