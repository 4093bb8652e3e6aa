"""DAgger's aggregated dataset ``D <- D u D_i``, persisted round by round.

An interactive run adds one round of labelled transitions at a time. Each round
is written as its own dataset folder (atomically: a temporary folder renamed into
place) before training on it, and the run's state (rounds finished, per-round
records, trainer and algorithm state) is written after the round, atomically, in
one file. A run killed at any moment therefore finds, on restart, the rounds of
its last committed state and nothing half-written: a round folder left by a round
that did not finish is overwritten when that round is collected again, and the
temporary folder of a round write that was killed is removed by the next write.

Round folders are dataset folders (:mod:`torchrl_il.data.demonstrations`, format 2:
raw tensor files and JSON, no pickle) and are checked as datasets are when read.

Layout of ``root``::

    rounds/round_000/    tensors/ (one raw file per tensor) + metadata.json
    rounds/round_001/
    state.pt             {"round": rounds finished, "records": [...], ...} (read as weights only)
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from torchrl_il import keys
from torchrl_il.data.demonstrations import (
    DemoDataset,
    check_fits,
    read_metadata,
    read_transitions,
    save_demonstrations,
)
from torchrl_il.data.tensor_files import DatasetError
from torchrl_il.io import atomic_torch_save, load_torch_file
from torchrl_il.runs import RunFolder

__all__ = ["RoundStore"]

STATE_FILE = "state.pt"
LOCK_FILE = "lock"
ROUNDS_DIR = "rounds"
ROUND_FIELDS = ("format_version", "round", "episodes", "transitions")


class RoundStore:
    """The rounds of one interactive run on disk.

    Args:
        root: the run's folder for its dataset and state (created if missing).
        metadata: recorded in every round's ``metadata.json`` (task, specs, ...).

    Example:
        >>> import tempfile
        >>> import torch
        >>> from tensordict import TensorDict
        >>> transitions = TensorDict(
        ...     {"observation": torch.zeros(4, 5), "episode": torch.zeros(4, dtype=torch.long)}, [4])
        >>> with RoundStore(tempfile.mkdtemp()) as store:
        ...     _ = store.write_round(0, transitions)
        ...     _ = store.commit({"round": 1})
        ...     store.aggregate(1).shape, store.load_state()
        (torch.Size([4]), {'round': 1})
    """

    def __init__(self, root: str | Path, *, metadata: dict | None = None) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.metadata = dict(metadata or {})
        # One writer at a time: a second run on the same folder (a restarted sweep
        # while an orphaned worker of the old one still runs) would interleave its
        # rounds with the first's. The lock is the kernel's, so a killed run
        # releases it and can be resumed.
        self._lock = RunFolder(self.root, lock_name=LOCK_FILE).acquire()

    def close(self) -> None:
        """Releases the folder for another run."""
        self._lock.release()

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
        return load_torch_file(path, what="interactive run state")

    def write_round(self, index: int, transitions: TensorDictBase) -> Path:
        """Persists round ``index``'s transitions (replacing a leftover of an unfinished try).

        A round can label nothing (a gate that never fired): its folder records that,
        with zero transitions.
        """
        episodes = transitions.get(keys.EPISODE, None)
        metadata = {
            **self.metadata,
            "round": index,
            "transitions": transitions.shape[0],
            "episodes": int(episodes.unique().numel()) if episodes is not None and episodes.numel() else 0,
        }
        return save_demonstrations(DemoDataset(transitions, metadata), self.round_path(index), replace=True)

    def read_rounds(self, count: int) -> list[TensorDictBase]:
        """The transitions of rounds ``0 .. count - 1`` (rounds that labelled nothing left out).

        Raises:
            DatasetError: a round folder is missing, corrupt or disagrees with its metadata.
            DatasetMismatchError: a round was collected on another task than this run's.
        """
        parts = []
        for i in range(count):
            path = self.round_path(i)
            try:
                metadata = read_metadata(path, required=ROUND_FIELDS)
            except FileNotFoundError:
                raise DatasetError(f"round folder {path} is missing or incomplete (no metadata.json)") from None
            if metadata["round"] != i:
                raise DatasetError(f"round folder {path} records round {metadata['round']!r}, not {i}")
            check_fits(metadata, path, task=self.metadata.get("task"))
            if metadata["transitions"]:
                # Episode ids continue across rounds, so a round's first id is not 0.
                parts.append(read_transitions(path, metadata, first_episode=None))
        return parts

    def commit(self, state: dict) -> Path:
        """Records that ``state["round"]`` rounds are finished (atomic)."""
        return atomic_torch_save(state, self.root / STATE_FILE)

    def aggregate(self, count: int) -> TensorDictBase:
        """``D_0 u ... u D_{count-1}`` as one flat TensorDict."""
        parts = self.read_rounds(count)
        return torch.cat(parts) if len(parts) > 1 else parts[0]
