"""Sweeps that resume: each job's identity and status, the sweep's summary, and its reader.

A run's ``results.json`` records ``config_hash``, the SHA-256 of its resolved config
without the keys that do not change the result (:data:`IGNORED_KEYS`: the logger,
progress bars, thread counts), and the resolved ``config`` itself. Starting the same
multirun again in the same sweep folder then skips every job whose results hold its
config (one log line; nothing is built and nothing is written but ``status.json``),
runs the killed and the unstarted ones, and lets interactive and GAIL jobs resume from
their last finished round or checkpoint. A folder holding another config's results is
refused in one line naming the keys that differ.

Every job writes ``status.json`` (``running``, ``finished``, ``skipped``, ``failed``, or
``stopped``: a signal asked it to stop and it saved its state, to resume from when started again);
:class:`SweepSummary`, a Hydra callback registered in ``conf/config.yaml``, counts them
when a multirun ends::

    sweep multirun/demo: 4 jobs: 2 finished, 2 skipped, 0 resumed, 0 failed, 0 missing

and the study scripts read a sweep, whole or partial, through :func:`read_sweep`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from torchrl_il.io import atomic_write_json, json_safe
from torchrl_il.runs import NEUTRAL_KEYS, resumable_checkpoint
from torchrl_il.run_dir import CONFIG_FILE, RESULTS_FILE, STATUS_FILE, RunDir, read_json_object

__all__ = [
    "IGNORED_KEYS",
    "NEUTRAL_KEYS",
    "Job",
    "NoFinishedRunError",
    "BUDGET_KEYS",
    "RESUMABLE_STATE",
    "RESULTS_FILE",
    "STATUS_FILE",
    "SweepConfigError",
    "SweepContents",
    "SweepSummary",
    "config_hash",
    "differing_keys",
    "finish_job",
    "mark_failed",
    "mark_stopped",
    "planned_jobs",
    "read_sweep",
    "result_config",
    "skip_if_finished",
    "start_job",
    "summarize_sweep",
]

log = logging.getLogger(__name__)

#: config keys that do not change a run's results: left out of its ``config_hash``
IGNORED_KEYS = ("logger", "train.progress", "train.threads")
#: budget keys an algorithm that resumes may raise on a finished run: it continues from its saved state
BUDGET_KEYS = ("algo.rounds", "algo.env_steps")
#: the saved state from which interactive runs (rounds) and GAIL runs (checkpoint) resume
RESUMABLE_STATE = ("interactive/state.pt", "gail/checkpoint.pt", "airl/checkpoint.pt", "sqil/checkpoint.pt")
#: the job statuses a sweep's summary counts
_COUNTED = ("finished", "skipped", "resumed", "failed", "missing")


class SweepConfigError(ValueError):
    """A run folder holds results that are not the run's own (another config, or unreadable)."""


class NoFinishedRunError(FileNotFoundError):
    """A sweep folder holds no finished run."""


# -- a job's identity ------------------------------------------------------------------


def _drop(tree: dict, dotted: str) -> None:
    *parents, last = dotted.split(".")
    for part in parents:
        tree = tree.get(part)
        if not isinstance(tree, dict):
            return
    tree.pop(last, None)


def _drop_if(tree: dict, dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    for part in parents:
        tree = tree.get(part)
        if not isinstance(tree, dict):
            return
    if last in tree and tree[last] == value:
        del tree[last]


def result_config(cfg: DictConfig | dict) -> dict:
    """The resolved config, as plain JSON values, without :data:`IGNORED_KEYS` nor the
    :data:`NEUTRAL_KEYS` at their neutral value."""
    tree = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    tree = json.loads(json.dumps(json_safe(tree)))  # a fresh copy, in the form results.json holds
    for dotted in IGNORED_KEYS:
        _drop(tree, dotted)
    for dotted, value in NEUTRAL_KEYS.items():
        _drop_if(tree, dotted, value)
    return tree


def config_hash(cfg: DictConfig | dict) -> str:
    """SHA-256 of :func:`result_config` in canonical JSON (sorted keys)."""
    text = json.dumps(result_config(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(tree, dict) or not tree:
        return {prefix: tree}
    out = {}
    for key, value in tree.items():
        out.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def differing_keys(a: DictConfig | dict, b: DictConfig | dict) -> list[str]:
    """The dotted keys whose values differ between two configs (:data:`IGNORED_KEYS` left out)."""
    fa, fb = _flatten(result_config(a)), _flatten(result_config(b))
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k, ...) != fb.get(k, ...))


# -- a job's status --------------------------------------------------------------------


def _hydra_job() -> dict:
    """The Hydra job's number and overrides, when this runs inside one."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return {}
    hc = HydraConfig.get()
    return {"job": int(OmegaConf.select(hc, "job.num", default=0) or 0),
            "overrides": list(OmegaConf.select(hc, "overrides.task", default=[]) or [])}


def _write_status(output_dir: Path, status: str, **fields) -> None:
    path = output_dir / STATUS_FILE
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json({"status": status, "time": time.time(), **_hydra_job(), **fields}, path)
    except OSError as err:
        raise SweepConfigError(f"cannot write {path}: {err.strerror or err}") from None


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except (OSError, ValueError):
        return False
    return True


def _resumable(output_dir: Path) -> bool:
    return any((output_dir / rel).is_file() for rel in RESUMABLE_STATE)


def skip_if_finished(cfg: DictConfig, output_dir: str | Path) -> dict | None:
    """Checks a run folder's ``results.json`` before a run starts in it.

    Returns:
        The results already in the folder when they hold this config: the job is then
        skipped (``status.json`` says so; nothing else is written). ``None`` when the
        folder has no results, or has a finished run that resumes with a larger budget.

    Raises:
        SweepConfigError: the folder's ``results.json`` holds another config's results
            (the message names the keys that differ), or cannot be read. A run that
            resumes (:data:`RESUMABLE_STATE`) may differ in :data:`BUDGET_KEYS` only:
            it continues with the larger budget.
    """
    output_dir = Path(output_dir)
    results_file = output_dir / RESULTS_FILE
    if not results_file.is_file():
        return None
    digest = config_hash(cfg)
    try:
        saved = json.loads(results_file.read_text())
    except (OSError, ValueError) as err:
        raise SweepConfigError(f"cannot read {results_file}: {err}") from None
    if not isinstance(saved, dict) or "config_hash" not in saved or "config" not in saved:
        raise SweepConfigError(
            f"{results_file} records no config_hash (written by an older version): remove it or "
            "choose another run folder"
        )
    if saved["config_hash"] == digest:
        _write_status(output_dir, "skipped", config_hash=digest)
        log.info("skipped: %s already holds the results of this config (config_hash %s)",
                 results_file, digest[:12])
        return saved
    keys = differing_keys(saved["config"], cfg)
    if keys and set(keys) <= set(BUDGET_KEYS) and _resumable(output_dir):
        return None
    raise SweepConfigError(
        f"{output_dir} holds the results of another config (differs in {', '.join(keys) or 'config_hash'}): "
        "choose another run folder or remove it"
    )


def start_job(cfg: DictConfig, output_dir: str | Path) -> None:
    """Marks a job ``running``; ``resumed`` when a previous attempt left saved state to resume from
    (:data:`RESUMABLE_STATE`, or the checkpoint a stopped BC run saved: :func:`~torchrl_il.runs.resumable_checkpoint`)."""
    output_dir = Path(output_dir)
    _write_status(output_dir, "running", config_hash=config_hash(cfg),
                  resumed=_resumable(output_dir) or resumable_checkpoint(output_dir) is not None,
                  pid=os.getpid())


def finish_job(output_dir: str | Path, digest: str) -> None:
    """Marks a job finished (``resumed`` when it started from a previous attempt's saved state)."""
    output_dir = Path(output_dir)
    resumed = bool((read_json_object(output_dir / STATUS_FILE) or {}).get("resumed", False))
    _write_status(output_dir, "finished", config_hash=digest, resumed=resumed)


def mark_failed(output_dir: str | Path, message: str, *, with_traceback: bool = False) -> None:
    """Marks a job failed, with its one-line message (and the traceback, for an unexpected error)."""
    output_dir = Path(output_dir)
    status = read_json_object(output_dir / STATUS_FILE) or {}
    if status.get("status") == "running" and status.get("pid") not in (None, os.getpid()) and _alive(status["pid"]):
        return  # another live run's folder (its lock refused this one): its status stays
    if status.get("status") in ("finished", "skipped") and (output_dir / RESULTS_FILE).is_file():
        return  # the finished results of another config, which refused this job: they keep their status
    extra = {"traceback": traceback.format_exc()} if with_traceback else {}
    try:
        _write_status(output_dir, "failed", error=message, **extra)
    except SweepConfigError:
        pass  # the job's own error is the one to report


def mark_stopped(output_dir: str | Path, stopped: BaseException) -> None:
    """Marks a job ``stopped``: a signal asked it to stop, and it saved its state (``stopped``
    is a :class:`~torchrl_il.runs.RunStopped`: the signal, and what was saved)."""
    output_dir = Path(output_dir)
    fields = {"signal": getattr(stopped, "signum", None), "error": str(stopped), "pid": os.getpid()}
    _write_status(output_dir, "stopped", **fields)


# -- a sweep's jobs --------------------------------------------------------------------


@dataclass
class Job:
    """One job of a sweep: its folder, its overrides, and its status (``None``: never started)."""

    path: Path
    overrides: list[str] = field(default_factory=list)
    status: str | None = None

    def describe(self, root: Path, *, status: bool = True) -> str:
        """``folder (overrides, status)``, the folder relative to ``root``."""
        try:
            name = str(self.path.relative_to(root)) or "."
        except ValueError:
            name = str(self.path)
        parts = [" ".join(self.overrides)] if self.overrides else []
        if status:
            parts.append({"running": "killed or still running", None: "not started",
                          "stopped": "stopped by a signal, resumes when started again"}.get(self.status, self.status))
        return f"{name} ({', '.join(parts)})" if parts else name


def planned_jobs(multirun_cfg: DictConfig) -> list[list[str]] | None:
    """The overrides of each job a multirun launches, in job order (``None`` if they cannot be told).

    Follows Hydra's basic sweeper: ``hydra.sweeper.params``, then the command line's
    overrides, and their cartesian product.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        params = OmegaConf.select(multirun_cfg, "hydra.sweeper.params", default=None) or {}
        arguments = [f"{k}={v}" for k, v in params.items()]
        arguments += list(OmegaConf.select(multirun_cfg, "hydra.overrides.task", default=[]) or [])
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

        overrides = OverridesParser.create().parse_overrides(arguments)
        return [job for batch in BasicSweeper.split_arguments(overrides, None) for job in batch]
    except (HydraException, ValueError, TypeError, KeyError):
        return None


def _job_folder(sweep_dir: Path, multirun_cfg: DictConfig, num: int) -> Path | None:
    sweep = OmegaConf.select(multirun_cfg, "hydra.sweep", default=None)
    template = OmegaConf.to_container(sweep, resolve=False).get("subdir") if sweep is not None else None
    if template not in (None, "${hydra.job.num}"):
        return None  # a folder named by other fields: known only once the job ran
    return sweep_dir / str(num)


def _job_of(folder: Path) -> Job:
    run = RunDir(folder)
    return Job(folder, run.overrides or [], run.status.get("status"))


def _sweep_jobs(sweep_dir: Path, multirun_cfg: DictConfig | None) -> list[Job]:
    """Every job of one sweep folder: the planned ones, and any other folder a job wrote."""
    jobs: dict[Path, Job] = {}
    plan = planned_jobs(multirun_cfg) if multirun_cfg is not None else None
    for num, overrides in enumerate(plan or []):
        folder = _job_folder(sweep_dir, multirun_cfg, num)
        if folder is None:
            break
        job = _job_of(folder)
        job.overrides = job.overrides or overrides
        jobs[folder] = job
    if plan is None or len(jobs) < len(plan):  # folders not named by the job number: those the jobs wrote
        for marker in (*sweep_dir.glob(f"*/{STATUS_FILE}"), *sweep_dir.glob(f"*/{CONFIG_FILE}")):
            folder = marker.parent if marker.name == STATUS_FILE else marker.parent.parent
            jobs.setdefault(folder, _job_of(folder))
    return sorted(jobs.values(), key=lambda j: (len(j.path.name), j.path.name))


@dataclass
class SweepContents:
    """What :func:`read_sweep` found: the finished runs, and the jobs without results."""

    root: Path
    runs: list[tuple[Path, dict]]
    missing: list[Job]

    @property
    def results(self) -> list[dict]:
        """The finished runs' results, in folder order."""
        return [r for _, r in self.runs]

    @property
    def run_dirs(self) -> list[RunDir]:
        """The finished runs as :class:`~torchrl_il.run_dir.RunDir`, in folder order, their results read."""
        return [RunDir(path, results=result) for path, result in self.runs]

    def missing_line(self) -> str | None:
        """One line naming the jobs without results, or ``None`` when there are none."""
        if not self.missing:
            return None
        return (f"{len(self.missing)} job(s) below {self.root} have no results.json and are left out: "
                + "; ".join(j.describe(self.root) for j in self.missing))


def read_sweep(root: str | Path, *, require: bool = True) -> SweepContents:
    """Reads every finished run below a folder (one sweep, several, or one run folder).

    Args:
        root: the folder.
        require: raise when no run below it finished.

    Returns:
        The finished runs ``(run folder, results)`` in path order, and the jobs that
        have no ``results.json``: planned by a sweep's ``multirun.yaml`` but never
        started, killed, still running, or failed.

    Raises:
        FileNotFoundError: ``root`` is not a directory.
        NoFinishedRunError: (with ``require``) no run below ``root`` finished; the
            message counts the jobs that did not.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a directory")
    runs = []
    for path in sorted(root.rglob(RESULTS_FILE)):
        run = RunDir(path.parent)
        if run.results is None:
            raise SweepConfigError(f"cannot read {path}: not a JSON object")
        runs.append((run.path, run.results))
    finished = {p for p, _ in runs}
    missing: dict[Path, Job] = {}
    sweeps = sorted(root.rglob("multirun.yaml"))
    for mr in sweeps:
        try:
            mcfg = OmegaConf.load(mr)
        except (OSError, ValueError):
            mcfg = None
        for job in _sweep_jobs(mr.parent, mcfg):
            if job.path not in finished:
                missing.setdefault(job.path, job)
    # a job folder outside any sweep folder found here (or a sweep whose multirun.yaml is gone)
    for marker in (*root.rglob(STATUS_FILE), *root.rglob(CONFIG_FILE)):
        folder = marker.parent if marker.name == STATUS_FILE else marker.parent.parent
        if folder not in finished and folder not in missing and not (folder / "multirun.yaml").exists():
            missing[folder] = _job_of(folder)
    contents = SweepContents(root, runs, sorted(missing.values(), key=lambda j: str(j.path)))
    if require and not runs:
        extra = f" ({len(contents.missing)} job(s) without results)" if contents.missing else ""
        raise NoFinishedRunError(f"no results.json below {root}: no run there completed{extra}")
    return contents


# -- the sweep's summary ---------------------------------------------------------------


def summarize_sweep(sweep_dir: str | Path, multirun_cfg: DictConfig | None = None) -> dict:
    """Counts a sweep's jobs by their status when it ended.

    Returns:
        ``{"jobs": N, "finished": a, "skipped": b, "resumed": c, "failed": d, "missing": e,
        "missing_jobs": [...], "failed_jobs": [...]}``; the five counts add up to ``N``.
        A job is ``missing`` when it has no ``status.json`` or one that still says
        ``running`` (killed), ``resumed`` when it finished from a previous attempt's state.
    """
    sweep_dir = Path(sweep_dir)
    if multirun_cfg is None and (sweep_dir / "multirun.yaml").is_file():
        multirun_cfg = OmegaConf.load(sweep_dir / "multirun.yaml")
    counts = dict.fromkeys(_COUNTED, 0)
    named: dict[str, list[str]] = {"missing": [], "failed": []}
    jobs = _sweep_jobs(sweep_dir, multirun_cfg) if sweep_dir.is_dir() else []
    for job in jobs:
        status = RunDir(job.path).status
        kind = status.get("status")
        if kind == "finished" and status.get("resumed"):
            kind = "resumed"
        if kind not in ("finished", "skipped", "resumed", "failed"):
            kind = "missing"
        counts[kind] += 1
        if kind in named:
            named[kind].append(job.describe(sweep_dir, status=kind == "missing")
                               + (f": {status['error']}" if status.get("error") else ""))
    return {"jobs": len(jobs), **counts, "missing_jobs": named["missing"], "failed_jobs": named["failed"]}


class SweepSummary(Callback):
    """Hydra callback: when a multirun ends, one line of job counts, and the jobs missing or failed.

    The summary goes to the console (standard error) and to ``sweep.json`` in the sweep
    folder. A sweep with a failed or missing job then exits with status 2, once every
    job had its turn.
    """

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        summary = summarize_sweep(sweep_dir, config)
        counts = ", ".join(f"{summary[k]} {k}" for k in _COUNTED)
        lines = [f"sweep {sweep_dir}: {summary['jobs']} jobs: {counts}"]
        if summary["failed_jobs"]:
            lines.append("failed: " + "; ".join(summary["failed_jobs"]))
        if summary["missing_jobs"]:
            lines.append("missing: " + "; ".join(summary["missing_jobs"]))
        try:
            atomic_write_json(summary, sweep_dir / "sweep.json")
        except OSError as err:
            lines.append(f"error: cannot write {sweep_dir / 'sweep.json'}: {err.strerror or err}")
        # The console, not a log record: Hydra's job logging still points at the last job's log file.
        sys.stderr.write("\n".join(lines) + "\n")
        sys.stderr.flush()
        if summary["failed"] or summary["missing"]:
            sys.exit(2)
