"""What keeps a run's finished work: output paths checked first, one writer per folder, one identity.

A run writes its results at the very end, after minutes or hours of work: so the
places it will write are checked before any work starts (:func:`check_output_dir`),
a second run cannot write the same folder at the same time (:class:`RunFolder`,
the kernel's ``flock``, released when the process dies, so a killed run can be
resumed), a resumed run must be the run that saved the folder's state
(:func:`check_identity`), training that stops being finite stops at once
(:class:`DivergenceError`) rather than overwriting a good checkpoint with NaN weights,
and a run asked to stop by a signal (:data:`STOP_SIGNALS`: what SLURM sends before a
preemption or the time limit) saves its state at its next safe point and stops
(:class:`StopRequest`, :class:`RunStopped`), to resume from it when started again.

Example:
    >>> import tempfile
    >>> folder = check_output_dir(tempfile.mkdtemp(), files=("results.json",))
    >>> with RunFolder(folder):
    ...     pass
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import signal
import sys
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from torchrl_il.io import atomic_write_json, json_safe
from torchrl_il.run_dir import CHECKPOINT_FILE

__all__ = [
    "IDENTITY_FILE",
    "NEUTRAL_KEYS",
    "held_lock_fds",
    "LOCK_FILE",
    "UNCHECKED_ON_RESUME",
    "DivergenceError",
    "OutputPathError",
    "RunDirCheck",
    "RunFolder",
    "RunFolderBusy",
    "RunIdentityError",
    "RunStopped",
    "STOP_SIGNALS",
    "StopRequest",
    "check_identity",
    "check_output_dir",
    "identity_differences",
    "nonfinite_value",
    "pass_on",
    "resumable_checkpoint",
    "run_identity",
    "stop_requested",
]

#: config keys added after runs were recorded, with the value at which a run is what it was
#: before the key existed: left out at that value, so that a sweep started before they were
#: added still skips its finished jobs and resumes its saved rounds (the action chunks,
#: ``docs/policies.md``; the dataset formats, ``docs/datasets.md``)
NEUTRAL_KEYS = {"policy.chunk": 1, "policy.execute": None, "policy.temporal_ensemble": None,
                "data.format": "auto", "data.id": None, "algo.collector": "multi_sync", "train.device": "auto"}

LOCK_FILE = ".lock"
IDENTITY_FILE = "identity.json"
#: what may change when a run is resumed: its length, its parallelism and where it runs, its progress bar
UNCHECKED_ON_RESUME = ("algo.rounds", "algo.env_steps", "algo.workers", "algo.collector", "train.threads",
                       "train.device", "train.progress")


class OutputPathError(ValueError):
    """A place the run will write cannot be written (a regular file in the way, no permission)."""


#: The file descriptors of the run-folder locks this process holds.
_HELD_LOCKS: set[int] = set()


def held_lock_fds() -> list[int]:
    """The file descriptors of the run-folder locks this process holds.

    A forked child process (an evaluation worker) closes them, without unlocking:
    the lock is the parent's, and must go when the parent stops, whatever the child does.
    """
    return sorted(_HELD_LOCKS)


class RunFolderBusy(ValueError):
    """Another live process holds the folder's lock."""


class RunIdentityError(ValueError):
    """A run folder holds the saved state of a run with other settings."""


class DivergenceError(ValueError):
    """Training produced a non-finite loss, gradient or parameter."""


#: the signals that ask a run to save its state and stop: SLURM sends SIGTERM before it
#: kills a preempted or timed-out job, the signal of ``sbatch --signal=USR1@<seconds>``
#: ahead of the time limit, and submitit's ``--signal=USR2@<signal_delay_s>``
STOP_SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)


class RunStopped(Exception):
    """A run stopped on a signal of :data:`STOP_SIGNALS`, its state saved at a safe point.

    Attributes:
        signum: the signal.
        where: what was saved, for the message (``"gradient step 120, checkpoint run/checkpoint.pt"``).
    """

    def __init__(self, signum: int, where: str) -> None:
        self.signum = int(signum)
        self.where = where
        super().__init__(f"stopped by {signal.Signals(self.signum).name} at {where}")


#: The signal a :class:`StopRequest` caught and that the run has not acted on yet.
_STOP: dict[str, int | None] = {"signum": None}


def stop_requested() -> int | None:
    """The signal that asked the run to stop (a :class:`StopRequest` caught it), or ``None``.

    The training loops read it at their safe points: the end of a gradient step (BC),
    of a collected batch (SAC, GAIL) or of a round (interactive runs, once the round
    is committed), save what they would save there, and raise :class:`RunStopped`.
    """
    return _STOP["signum"]


class StopRequest:
    """Catches :data:`STOP_SIGNALS` while a run works, so that it stops at a safe point.

    Inside the context a signal sets :func:`stop_requested` instead of ending the
    process; the previous handlers come back on exit, and :func:`pass_on` then hands the
    signal to a Python handler among them (submitit's, which requeues the job on SLURM). Signal handlers can only be set
    in the main thread: elsewhere (a thread of a launcher) the context does nothing
    and the signals keep their handlers.

    Example:
        >>> with StopRequest():
        ...     stop_requested() is None
        True
    """

    def __init__(self, signals: tuple[int, ...] = STOP_SIGNALS) -> None:
        self.signals = signals
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        _STOP["signum"] = signum

    def __enter__(self) -> StopRequest:
        _STOP["signum"] = None
        if threading.current_thread() is threading.main_thread():
            for signum in self.signals:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()
        _STOP["signum"] = None


def pass_on(signum: int) -> None:
    """Hands ``signum`` to the handler installed before the run, once it has saved its state and stopped.

    A Python handler (submitit's, which requeues the job) runs now, and may end the
    process itself; with the default handler or none this returns, and the caller exits
    with status ``128 + signum``, as the signal would have ended the process, but after
    the process's own cleanup.
    """
    if callable(signal.getsignal(signum)):
        signal.raise_signal(signum)


def nonfinite_value(value: float) -> str:
    """``"nan"``, ``"inf"`` or ``"-inf"``, as a message names a value."""
    return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")


def check_output_dir(path: str | Path, *, files: Iterable[str] = (), label: str = "run folder") -> Path:
    """Checks that ``path`` is (or can be created as) a writable folder, before any work starts.

    Args:
        path: the folder the run writes.
        files: names of files the run will write in it; none may be a folder.
        label: how the message names the folder (``"run folder"``; an option such as
            ``"out="`` is followed by the path without a space).

    Returns:
        ``path`` as a :class:`~pathlib.Path` (not created).

    Raises:
        OutputPathError: a component of ``path`` is a regular file, the folder or its
            first existing parent is not writable, or one of ``files`` is a folder.
    """
    path = Path(path)
    named = f"{label}{path}" if label.endswith("=") else f"{label} {path}"
    existing = path
    while not existing.exists():
        if existing.is_symlink():  # a dangling link: mkdir would fail on it
            raise OutputPathError(f"{named} cannot be created: {existing} is a broken link")
        existing = existing.parent
    if not existing.is_dir():
        raise OutputPathError(f"{named} cannot be created: {existing} is a regular file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        what = "is not writable" if existing == path else "is not writable, so the folder cannot be created"
        raise OutputPathError(f"{named} cannot be written: {existing} {what}")
    for name in files:
        target = path / name
        if target.is_dir():
            raise OutputPathError(
                f"{target} is a folder; the run writes its {name} there: remove it or choose another {label.rstrip('=')}"
            )
    return path


class RunFolder:
    """The one writer of a folder: the kernel's exclusive ``flock`` on a lock file in it.

    The lock is released by :meth:`release` or when the process dies (a killed run
    leaves no stale lock behind), so the next run can resume the folder.

    Args:
        path: the folder (created if missing).
        lock_name: the lock file's name in it.

    Raises:
        RunFolderBusy: (on :meth:`acquire`) another live process holds the lock.

    Example:
        >>> import tempfile
        >>> with RunFolder(tempfile.mkdtemp()) as folder:
        ...     folder.held
        True
    """

    def __init__(self, path: str | Path, *, lock_name: str = LOCK_FILE) -> None:
        self.path = Path(path)
        self.lock_name = lock_name
        self._file = None

    @property
    def held(self) -> bool:
        return self._file is not None

    def acquire(self) -> RunFolder:
        """Takes the lock without waiting; returns ``self``."""
        if self._file is not None:
            return self
        self.path.mkdir(parents=True, exist_ok=True)
        lock = open(self.path / self.lock_name, "a")  # noqa: SIM115 - held until release
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            raise RunFolderBusy(
                f"another run is writing {self.path}; stop it or use another run directory"
            ) from None
        self._file = lock
        _HELD_LOCKS.add(lock.fileno())
        return self

    def release(self) -> None:
        """Releases the lock for another run."""
        if self._file is not None:
            _HELD_LOCKS.discard(self._file.fileno())
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None

    def __enter__(self) -> RunFolder:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, Mapping) and obj:
        flat = {}
        for key, value in obj.items():
            flat.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
        return flat
    return {prefix: obj}


def identity_differences(saved: Mapping, current: Mapping) -> list[str]:
    """``"key (saved saved, now now)"`` for each dotted key whose value differs, in ``current``'s order
    (a key of :data:`NEUTRAL_KEYS` unset on one side and at its neutral value on the other does not)."""
    a, b = _flatten(saved), _flatten(current)
    missing = object()
    keys = list(b) + [k for k in a if k not in b]
    out = []
    for key in keys:
        old, new = a.get(key, missing), b.get(key, missing)
        # A key added since the folder was saved, at the value that changes nothing, is no difference.
        neutral = NEUTRAL_KEYS.get(key, missing)
        if neutral is not missing and missing in (old, new) and (old if new is missing else new) == neutral:
            continue
        if old != new:
            old_text = "unset" if old is missing else repr(old)
            new_text = "unset" if new is missing else repr(new)
            out.append(f"{key} ({old_text} saved, {new_text} now)")
    return out


def run_identity(cfg: DictConfig) -> dict:
    """What makes a resumed run the run that saved its folder: task, expert, algorithm,
    policy, backbone, seed, data and training settings (the per-round budget among the
    algorithm's), less :data:`UNCHECKED_ON_RESUME`, the logger and the evaluation."""

    def part(name: str):
        node = OmegaConf.select(cfg, name)
        return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node

    identity = {"task": cfg.env.name, "expert": part("expert"), "algo": part("algo"), "policy": part("policy"),
                "backbone": part("backbone"), "seed": cfg.seed, "data": part("data"), "train": part("train")}
    for key in UNCHECKED_ON_RESUME:
        group, name = key.split(".")
        if isinstance(identity.get(group), dict):
            identity[group].pop(name, None)
    return identity


def resumable_checkpoint(folder: str | Path) -> Path | None:
    """The ``checkpoint.pt`` a BC run left in ``folder`` to resume from, or ``None``.

    Only a checkpoint beside the ``identity.json`` its run recorded (:func:`check_identity`)
    is resumed from; any other file of that name is left alone, and overwritten only by a
    good checkpoint.
    """
    folder = Path(folder)
    checkpoint = folder / CHECKPOINT_FILE
    return checkpoint if checkpoint.is_file() and (folder / IDENTITY_FILE).is_file() else None


def check_identity(folder: str | Path, identity: Mapping, *, resuming: bool, holds: str = "the saved rounds") -> None:
    """Refuses to resume ``folder`` under another identity; records ``identity`` otherwise.

    Args:
        folder: the run folder (``identity.json`` lives there).
        identity: what makes the run the same run (JSON-able, nested).
        resuming: whether the folder holds saved progress that the run will continue;
            without it the identity is simply (re)written.
        holds: what the folder holds, for the message.

    Raises:
        RunIdentityError: the saved identity differs; the message names each key with
            both values.
    """
    path = Path(folder) / IDENTITY_FILE
    current = json.loads(json.dumps(json_safe(dict(identity))))
    if resuming and path.is_file():
        try:
            saved = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise RunIdentityError(f"{path} cannot be read ({err}); remove the run folder or choose another") from None
        differences = identity_differences(saved, current)
        if differences:
            raise RunIdentityError(
                f"run folder {folder} holds {holds} of another run: {'; '.join(differences)}"
            )
        return
    # A folder saved before identities were recorded is resumed as it is, and gets one.
    atomic_write_json(current, path)


class RunDirCheck(Callback):
    """Hydra callback: refuses a run or sweep folder that cannot be created, in one line.

    Hydra creates the run folder before the task function runs; where a regular file
    stands in its path, or its parent is not writable, it would fail with a traceback.
    Registered in ``conf/config.yaml`` under ``hydra.callbacks``.
    """

    @staticmethod
    def _check(path: str, option: str) -> None:
        try:
            check_output_dir(path, label=option)
        except OutputPathError as err:
            sys.stderr.write(f"error: {err}\n")
            sys.exit(2)

    def on_run_start(self, config, **kwargs) -> None:
        self._check(str(config.hydra.run.dir), "hydra.run.dir=")

    def on_multirun_start(self, config, **kwargs) -> None:
        self._check(str(config.hydra.sweep.dir), "hydra.sweep.dir=")
