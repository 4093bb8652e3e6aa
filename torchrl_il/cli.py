"""What the scripts share: turning a Hydra job into a run, and errors into one line."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

# The schemas only: ``--help`` and Hydra's composition need nothing more. What a job
# runs (torch, TorchRL, dm-control) is imported when a job starts.
from torchrl_il.config import register_configs

__all__ = ["collect_entry", "error_line", "export_entry", "fail", "hydra_entry", "register_configs", "train_expert_entry"]

log = logging.getLogger("torchrl_il")


def fail(message: str) -> None:
    """Prints ``error: message`` on stderr and exits with status 2."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


#: What the entry points turn into one line: bad input, and the failures of files and runs that name their cause.
EXPLAINED_ERRORS = (ValueError, OSError, RuntimeError)


def error_line(err: BaseException) -> str:
    """The one line that explains an error of :data:`EXPLAINED_ERRORS` to the user.

    Bad input (``ValueError``, ``FileNotFoundError``, ``FileExistsError``) is the
    library's own message. Any other ``OSError`` names its path and cause
    (``PermissionError: [Errno 13] Permission denied: 'run/results.json'`` becomes
    ``run/results.json: permission denied (PermissionError)``); a ``RuntimeError`` is
    its first line, with its type. The full traceback is shown with ``HYDRA_FULL_ERROR=1``.

    Example:
        >>> error_line(IsADirectoryError(21, "Is a directory", "run/results.json"))
        'run/results.json: is a directory (IsADirectoryError)'
    """
    if isinstance(err, (ValueError, FileNotFoundError, FileExistsError)):
        return str(err)
    if isinstance(err, OSError):
        cause = (err.strerror or str(err) or type(err).__name__).strip()
        cause = cause[:1].lower() + cause[1:]
        if err.filename is None:
            return f"{cause} ({type(err).__name__})"
        where = f"{err.filename} -> {err.filename2}" if err.filename2 is not None else f"{err.filename}"
        return f"{where}: {cause} ({type(err).__name__})"
    text = str(err).strip()
    first = text.splitlines()[0] if text else "no message"
    return f"{type(err).__name__}: {first} (HYDRA_FULL_ERROR=1 shows the traceback)"


def _full_error() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


def hydra_entry(cfg: DictConfig) -> dict:
    """Runs the experiment of a Hydra job in its run directory.

    Runs of one multirun share a wandb group named after the sweep directory.
    Errors the library raises for bad input (``ValueError``, ``FileNotFoundError``),
    and ``OSError`` / ``RuntimeError``, end the process with one line naming the cause
    (:func:`error_line`) and status 2; ``HYDRA_FULL_ERROR=1`` shows the traceback
    instead. In a multirun a failed job prints its line and returns, so that the
    other jobs run; the sweep exits with status 2 at its end
    (:class:`torchrl_il.sweeps.SweepSummary`).

    A run stopped by a signal of :data:`~torchrl_il.runs.STOP_SIGNALS` (SIGTERM, SIGUSR1,
    submitit's SIGUSR2; :class:`~torchrl_il.runs.RunStopped`: its state saved) prints one
    line saying where it stopped, hands the signal to the Python handler installed
    before the run if any (:func:`~torchrl_il.runs.pass_on`: under submitit, its handler
    requeues the job), and otherwise exits with status ``128 + signal`` (143 for
    SIGTERM), as the signal would have ended the process, in a multirun too: the signal
    asked the whole process to stop, so no further job starts. Started again with the
    same run folder (``hydra.run.dir``, or the sweep's ``hydra.sweep.dir``) it resumes.
    """

    from torchrl_il.experiment import run
    from torchrl_il.runs import RunStopped, pass_on

    # TorchRL announces every storage it allocates at INFO; a run in rounds makes many.
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    hc = HydraConfig.get()
    output_dir = Path(hc.runtime.output_dir)
    if hc.mode == RunMode.MULTIRUN:
        group = Path(hc.sweep.dir).name
        group = f"{Path(hc.sweep.dir).parent.name}_{group}"
    else:
        group = output_dir.name
    multirun = hc.mode == RunMode.MULTIRUN
    try:
        return run(cfg, output_dir, group=group, multirun=multirun)
    except RunStopped as stopped:
        job = f"job {hc.job.num}: " if multirun else ""
        print(f"{job}{stopped}; start it again with the same run folder ({output_dir}) to resume",
              file=sys.stderr, flush=True)
        pass_on(stopped.signum)
        sys.exit(128 + stopped.signum)
    except EXPLAINED_ERRORS as err:
        if _full_error():
            raise
        if multirun:  # one job's bad input: its line, and the sweep goes on (it exits 2 at the end)
            return _job_failed(output_dir, hc.job.num, error_line(err))
        fail(error_line(err))
    except Exception as err:
        if not multirun or _full_error():
            raise
        return _job_failed(output_dir, hc.job.num, f"{type(err).__name__}: {err}", with_traceback=True)


def _job_failed(output_dir: Path, num: int, message: str, *, with_traceback: bool = False) -> None:
    """A failed job of a multirun: ``error: job N: message`` and its ``status.json``; no exit."""
    from torchrl_il.sweeps import STATUS_FILE, mark_failed

    mark_failed(output_dir, message, with_traceback=with_traceback)
    where = f" (traceback in {output_dir / STATUS_FILE})" if with_traceback else ""
    print(f"error: job {num}: {message}{where}", file=sys.stderr)


def collect_entry(cfg: DictConfig) -> None:
    """Collects ``cfg.episodes`` expert episodes and writes the dataset folder ``cfg.out``."""
    from torchrl_il.collectors import collect_demonstrations
    from torchrl_il.data import save_demonstrations
    from torchrl_il.envs import get_task, make_env
    from torchrl_il.experts import expert_options, make_expert
    from torchrl_il.runs import check_output_dir

    try:
        if cfg.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {cfg.episodes}")
        if Path(cfg.out).exists():
            raise FileExistsError(f"{cfg.out} already exists; remove it or choose another out=")
        check_output_dir(cfg.out, label="out=")
        get_task(cfg.env.name)
        env = make_env(cfg.env.name)
        expert = make_expert(cfg.env.name, cfg.expert.kind, action_spec=env.action_spec,
                             **expert_options(cfg.expert, seed=cfg.seed))
        env.close()
        dataset = collect_demonstrations(
            cfg.env.name, expert, cfg.episodes, seed=cfg.seed,
            num_envs=cfg.env.num_envs, expert_name=cfg.expert.kind,
        )
        path = save_demonstrations(dataset, cfg.out)
    except EXPLAINED_ERRORS as err:
        if _full_error():
            raise
        fail(error_line(err))
    log.info(
        "wrote %s: %d episodes, %d transitions, expert return %.1f",
        path, dataset.num_episodes, len(dataset), dataset.metadata["return_mean"],
    )


def export_entry(src: str | Path, fmt: str, out: str | Path) -> Path:
    """Writes the project dataset ``src`` as a Minari or LeRobot v3 dataset ``out`` (``scripts/export_dataset.py``).

    Errors of the input are one line on stderr and exit status 2.
    """
    from torchrl_il.data.interchange import export_dataset
    from torchrl_il.runs import check_output_dir

    try:
        if Path(out).exists():
            raise FileExistsError(f"{out} already exists; remove it or choose another --out")
        check_output_dir(out, label="--out ")
        path = export_dataset(src, fmt, out)
    except EXPLAINED_ERRORS as err:
        if _full_error():
            raise
        fail(error_line(err))
    log.info("wrote %s (%s) from %s", path, fmt, src)
    return path


def train_expert_entry(cfg: DictConfig) -> None:
    """Trains and exports a SAC expert in ``cfg.run_dir`` (Hydra's run directory by default)."""
    from torchrl_il.algorithms.expert_training import train_expert

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    try:
        train_expert(cfg, cfg.run_dir)
    except EXPLAINED_ERRORS as err:
        if _full_error():
            raise
        fail(error_line(err))
