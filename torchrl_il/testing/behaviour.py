"""A fixed set of tiny runs whose metrics are recorded, so that a later tree can be checked against them.

Each :class:`Case` runs a real entry point (``scripts/train.py``, ``scripts/collect_demos.py``,
``scripts/aggregate.py`` and the analysis scripts) in a fresh folder with tiny budgets and one
thread. :func:`run_case` returns its metrics as a flat mapping from a slash-joined key path to a
number (or a boolean, a ``None``, a hash, a label): everything in ``results.json`` except timings
and the config echo, or for an analysis script the numbers of the page section it writes. A record
(``tests/behaviour/recorded.json``) holds these mappings; :func:`compare_metrics` classifies a
rerun against it as ``same`` (bit-identical), ``close`` (within round-off) or ``DIFFERS``, and
:data:`EXPECTED` names the cases whose difference is intended.

Example:
    >>> from torchrl_il.testing.behaviour import compare_metrics, extract_metrics
    >>> old = extract_metrics({"eval": {"return_mean": 1.0}, "time": {"total_s": 3.0}})
    >>> old
    {'eval/return_mean': 1.0}
    >>> compare_metrics(old, {"eval/return_mean": 1.0 + 1e-12}).status
    'close'
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from torchrl_il.io import atomic_write_json

__all__ = [
    "compare",
    "record",
    "CASES",
    "ANALYSIS_CASES",
    "SYNTHETIC_RUNS",
    "CONFIG_KEYS",
    "EXPECTED",
    "RTOL",
    "ATOL",
    "Case",
    "Comparison",
    "BehaviourError",
    "extract_metrics",
    "section_metrics",
    "compare_metrics",
    "classify",
    "run_case",
    "run_cases",
    "select_cases",
    "load_record",
    "record_payload",
    "default_record_path",
]

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "scripts"

RTOL = 1e-6
"""Relative tolerance under which two floats count as the same up to round-off."""
ATOL = 1e-12
"""Absolute tolerance for values at zero (a return of 1e-39 against 0.0)."""

Status = Literal["same", "close", "DIFFERS", "expected difference", "missing"]

# Top-level keys of results.json that echo the configuration (the whole config, its hash, the
# backbone's and the algorithm's options): options move between nodes in a refactor while the
# metrics must not.
CONFIG_KEYS = frozenset({"config", "config_hash", "backbone", "algo_settings"})

EXPECTED: dict[str, str] = {}
"""Case name -> why its metrics are meant to change; such a case shows ``expected difference``."""


class BehaviourError(ValueError):
    """A case that cannot run or be read, or a record that cannot be used."""


def _is_timing(key: str) -> bool:
    return key == "time" or "time" in key or key.endswith("_s") or key == "updates_per_s"


def extract_metrics(results: Any, *, prefix: str = "") -> dict[str, Any]:
    """The metrics of a ``results.json``, flattened, without timings or the config echo.

    Kept: every number, boolean and ``None`` at any depth (lists indexed by position),
    under keys like ``"rounds/1/eval/return_mean"``. Dropped: strings (names echo the
    command), the top-level echoes of the configuration (:data:`CONFIG_KEYS`), and every
    subtree whose key is ``time``, contains ``time`` or ends in ``_s``.

    Args:
        results: the parsed JSON.
        prefix: key path of ``results`` itself.

    Returns:
        A flat mapping, keys sorted.
    """
    out: dict[str, Any] = {}
    if isinstance(results, Mapping):
        items: Iterable[tuple[str, Any]] = ((str(k), v) for k, v in results.items())
    elif isinstance(results, list):
        items = ((str(i), v) for i, v in enumerate(results))
    else:
        if results is None or isinstance(results, (bool, int, float)):
            out[prefix] = results
        return out
    for key, value in items:
        if isinstance(results, Mapping) and (_is_timing(key) or (not prefix and key in CONFIG_KEYS)):
            continue
        out.update(extract_metrics(value, prefix=f"{prefix}/{key}" if prefix else key))
    return dict(sorted(out.items()))


@dataclass(frozen=True)
class Comparison:
    """How a rerun's metrics stand against the record.

    Attributes:
        status: ``same``, ``close``, ``DIFFERS``, ``expected difference`` or ``missing``.
        differences: ``(key, recorded, now)`` for each differing key, in key order.
        reason: for an expected difference, why.
    """

    status: Status
    differences: tuple[tuple[str, Any, Any], ...] = ()
    reason: str = ""

    def line(self, name: str, *, shown: int = 3) -> str:
        """One line for a report: the case, its status and the first differing keys."""
        text = f"{name}: {self.status}"
        if self.reason:
            text += f" ({self.reason})"
        if self.differences:
            parts = [f"{k} recorded {a!r} now {b!r}" for k, a, b in self.differences[:shown]]
            more = len(self.differences) - shown
            text += ": " + "; ".join(parts) + (f"; and {more} more" if more > 0 else "")
        return text


_ABSENT = "<absent>"


def _close(a: Any, b: Any) -> bool:
    # Only floats carry round-off; a count that changes, or changes type, is a change.
    return type(a) is float and type(b) is float and math.isclose(a, b, rel_tol=RTOL, abs_tol=ATOL)


def compare_metrics(recorded: Mapping[str, Any], now: Mapping[str, Any]) -> Comparison:
    """Compare two flat metric mappings.

    ``same`` when every key and value is identical (``1`` and ``1.0`` are not: a type
    change is a change); ``close`` when the keys match and each differing value is a
    float within :data:`RTOL` (or :data:`ATOL` near zero); ``DIFFERS`` otherwise.

    Args:
        recorded: the recorded metrics.
        now: the rerun's metrics.

    Returns:
        The :class:`Comparison`, whose ``differences`` list every key that is not identical.
    """
    differences = []
    for key in sorted(set(recorded) | set(now)):
        a, b = recorded.get(key, _ABSENT), now.get(key, _ABSENT)
        if type(a) is not type(b) or a != b:
            differences.append((key, a, b))
    if not differences:
        return Comparison("same")
    if all(_close(a, b) for _, a, b in differences):
        return Comparison("close", tuple(differences))
    return Comparison("DIFFERS", tuple((k, a, b) for k, a, b in differences if not _close(a, b)))


def classify(name: str, recorded: Mapping[str, Any] | None, now: Mapping[str, Any],
             *, expected: Mapping[str, str] = EXPECTED) -> Comparison:
    """Compare one case and apply the table of expected differences.

    Args:
        name: the case.
        recorded: its recorded metrics, ``None`` when the record lacks the case.
        now: its metrics now.
        expected: case name -> why it is meant to differ.

    Returns:
        ``missing`` for a case the record lacks; a ``DIFFERS`` of a case in ``expected``
        becomes ``expected difference`` with the reason; otherwise :func:`compare_metrics`.
    """
    if recorded is None:
        return Comparison("missing", reason="not in the record; run record")
    result = compare_metrics(recorded, now)
    if result.status == "DIFFERS" and name in expected:
        return Comparison("expected difference", result.differences, expected[name])
    if result.status != "DIFFERS" and name in expected:
        return Comparison(result.status, result.differences, f"a difference was expected: {expected[name]}")
    return result


@dataclass(frozen=True)
class Case:
    """One tiny run of an entry point.

    Attributes:
        name: the case's name in the record.
        script: the script under ``scripts/``.
        args: its command-line arguments; the runner adds the run folder.
        kind: ``train`` (a ``results.json``), ``resume`` (a run killed by SIGKILL after its
            first round, then run again), ``collect`` (a demonstration dataset) or
            ``aggregate`` (a 2-job multirun summarized by ``scripts/aggregate.py``) or
            ``analysis`` (an analysis script over a folder of runs, read from the section of
            the results page it writes); its ``args`` name the runs folder, the page and the
            figure as ``{runs}``, ``{doc}`` and ``{png}``.
        runs: for ``analysis``, the overrides of a ``scripts/train.py`` multirun that makes
            the runs folder.
        inputs: for ``analysis``, the name of a fixed set of run folders in
            :data:`SYNTHETIC_RUNS` written as the runs folder instead.
    """

    name: str
    script: str
    args: tuple[str, ...]
    kind: Literal["train", "resume", "collect", "aggregate", "analysis"] = "train"
    runs: tuple[str, ...] = ()
    inputs: str | None = None

    def command(self, folder: Path) -> list[str]:
        """The command line of the case's main run, with its output under ``folder``."""
        if self.kind == "analysis":
            places = {"runs": str(folder / "runs"), "doc": str(folder / "page.md"), "png": str(folder / "figure.png")}
            return [sys.executable, str(SCRIPTS / self.script), *(a.format(**places) for a in self.args)]
        if self.kind == "collect":
            where = [f"out={folder / 'dataset'}", f"hydra.run.dir={folder / 'run'}"]
        elif self.kind == "aggregate":
            # Hydra reads --multirun only in front of the overrides.
            return [sys.executable, str(SCRIPTS / self.script), "-m", *self.args,
                    f"hydra.sweep.dir={folder / 'sweep'}"]
        else:
            where = [f"hydra.run.dir={folder / 'run'}"]
        return [sys.executable, str(SCRIPTS / self.script), *self.args, *where]


# Every run: no logger, no progress bar, one thread, two evaluation episodes, two envs, a small net.
QUIET = ("logger=none", "train.progress=false", "train.threads=1", "eval.episodes=2", "env.num_envs=2",
         "policy.num_cells=[32,32]")
BC = (*QUIET, "env=point_mass_easy", "train.steps=20", "data.num_demos=1", "data.val_episodes=1")
ROUNDS = (*QUIET, "algo.labels_per_round=100", "algo.episode_steps=50", "algo.steps_per_round=30")
DAGGER = (*ROUNDS, "env=reacher_easy", "algo=dagger", "algo.rounds=3")
GAIL = (*QUIET, "env=pendulum_swingup", "algo=gail", "algo.env_steps=256", "algo.init_random_steps=64",
        "algo.frames_per_batch=32", "algo.eval_every=128", "algo.checkpoint_every=128", "data.num_demos=1",
        "data.val_episodes=1", "eval.sample=false", "train.batch_size=32", "algo.critic_num_cells=[32,32]",
        "algo.disc_num_cells=[32,32]", "algo.buffer_size=1000", "algo.bc_steps=20", "algo.compile=false")
HEADS = ("gaussian", "deterministic", "mog", "cvae", "realnvp", "svgd", "autoregressive", "diffusion", "act")

CASES: tuple[Case, ...] = (
    *(Case(f"bc_{head}", "train.py", (*BC, f"policy={head}")) for head in HEADS),
    *(Case(f"bc_{head}_compiled", "train.py", (*BC, f"policy={head}", "train.compile=true"))
      for head in ("gaussian", "deterministic")),
    Case("bc_history", "train.py", (*BC, "env=cartpole_balance", "backbone=history", "backbone.length=4")),
    Case("bc_lstm", "train.py", (*BC, "env=cartpole_balance", "backbone=lstm", "backbone.hidden_size=32",
                                 "backbone.sequence_length=8")),
    Case("bc_sincos", "train.py", (*BC, "env=reacher_easy", "backbone.angles=sincos")),
    Case("dagger_workers0", "train.py", (*DAGGER, "algo.workers=0")),
    Case("dagger_workers2", "train.py", (*DAGGER, "algo.workers=2")),
    Case("dagger_killed_resumed", "train.py", (*DAGGER, "algo.workers=0"), kind="resume"),
    Case("dart", "train.py", (*ROUNDS, "env=reacher_easy", "algo=dart", "algo.rounds=2", "algo.noise_std=0.3")),
    Case("hg_dagger_expert_gate", "train.py", (*ROUNDS, "env=point_mass_easy", "algo=hg_dagger", "algo.rounds=2",
                                               "algo.threshold=1.0", "algo.max_steps_factor=1")),
    Case("hg_dagger_ensemble_gate", "train.py", (*ROUNDS, "env=reacher_easy", "algo=hg_dagger_ensemble",
                                                 "algo.rounds=2", "algo.ensemble_size=2", "algo.max_steps_factor=2")),
    Case("hg_dagger_ensemble_sincos", "train.py", (*ROUNDS, "env=reacher_easy", "algo=hg_dagger_ensemble",
                                                   "algo.rounds=2", "algo.ensemble_size=2",
                                                   "algo.max_steps_factor=2", "backbone.angles=sincos")),
    Case("bc_corrective", "train.py", (*ROUNDS, "env=cartpole_swingup", "algo=bc_corrective", "algo.rounds=2")),
    Case("gail", "train.py", GAIL),
    Case("collect_demos", "collect_demos.py", ("env=point_mass_easy", "episodes=2"), kind="collect"),
    Case("aggregate", "train.py", (*BC, "env=cartpole_balance", "seed=0,1"), kind="aggregate"),
)
"""The recorded cases, cheapest first within each group."""


def _write_run(root: Path, name: str, result: dict[str, Any], cfg: dict[str, Any]) -> None:
    run = root / name
    (run / ".hydra").mkdir(parents=True)
    (run / "results.json").write_text(json.dumps(result))
    # JSON is YAML, so the config needs no YAML writer.
    (run / ".hydra" / "config.yaml").write_text(json.dumps(cfg))


def _bc_run(root: Path, name: str, *, task: str, seed: int, backbone: dict[str, Any], value: float,
            success: float | None = None, val_loss: float = -1.0, val_error: float = 0.1, expert: str = "scripted",
            algo: str = "bc", loss: dict[str, Any] | None = None) -> None:
    result = {"task": task, "algo": algo, "policy": "gaussian", "backbone": backbone, "seed": seed,
              "eval": {"normalized_return": value, "success_rate": success, "val_loss": val_loss,
                       "val_action_error": val_error, "episodes": 10},
              "data": {"demo_episodes": 10, "expert_labels": 10000}, "time": {"total_s": 60.0}}
    cfg = {"expert": {"kind": expert}, "algo": {"name": algo, "mix_mode": "episode"}, "backbone": backbone,
           "train": {"steps": 100, "batch_size": 64}, "seed": seed, "loss": loss or {}}
    _write_run(root, name, result, cfg)


def _nonmarkov_memory(root: Path) -> None:
    for seed in range(3):
        for label, backbone, success in (("mlp", {"name": "mlp"}, 0.4 + 0.1 * seed),
                                         ("history", {"name": "history", "length": 4}, 0.6 + 0.05 * seed),
                                         ("lstm", {"name": "lstm"}, 1.0 - 0.05 * seed)):
            _bc_run(root, f"{label}{seed}", task="point_mass_cue", seed=seed, backbone=backbone,
                    value=0.3 + success / 2, success=success)


def _nonmarkov_history(root: Path) -> None:
    for seed in range(3):
        for expert in ("delayed", "smoothed"):
            for label, backbone, gain in (("mlp", {"name": "mlp"}, 0.0),
                                          ("history4", {"name": "history", "length": 4}, 0.3),
                                          ("history8", {"name": "history", "length": 8}, 0.35),
                                          ("lstm", {"name": "lstm"}, 0.4)):
                _bc_run(root, f"{expert}_{label}{seed}", task="cartpole_balance", seed=seed, backbone=backbone,
                        expert=expert, value=0.5 + gain + 0.01 * seed, val_loss=-1.0 - gain - 0.02 * seed,
                        val_error=0.2 - gain / 4 + 0.005 * seed)


def _nonmarkov_copycat(root: Path) -> None:
    copy = {"name": "mlp", "previous_action": True}
    for seed, (clean, copied, dropped, dagger) in enumerate([(1.0, 0.3, 0.95, 0.6), (0.98, 0.35, 0.97, 0.7),
                                                             (0.99, 0.25, 0.9, 0.65)]):
        _bc_run(root, f"clean{seed}", task="cartpole_balance", seed=seed, backbone={"name": "mlp"}, value=clean)
        _bc_run(root, f"copy{seed}", task="cartpole_balance", seed=seed, backbone=copy, value=copied)
        _bc_run(root, f"drop{seed}", task="cartpole_balance", seed=seed, backbone=copy, loss={"action_dropout": 0.5},
                value=dropped)
        _bc_run(root, f"dagger{seed}", task="cartpole_balance", seed=seed, backbone=copy, value=dagger,
                algo="dagger")


def _adversarial(root: Path) -> None:
    for seed in range(3):
        for algo, bc_steps, final in (("bc", 0, 0.5), ("dagger", 0, 0.8), ("gail", 0, 0.6), ("gail", 500, 0.7)):
            name = f"{algo}{'_bc' if bc_steps else ''}{seed}"
            value = final + 0.02 * seed
            result: dict[str, Any] = {"task": "cartpole_swingup", "algo": algo, "seed": seed,
                                      "eval": {"normalized_return": value}, "time": {"total_s": 120.0},
                                      "data": {"expert_labels": 10_000}}
            if algo == "gail":
                result["algo_settings"] = {"bc_steps": bc_steps}
                result["data"]["env_steps"] = 40_000
                result["evaluations"] = [{"env_steps": steps, "expert_labels": 10_000,
                                          "normalized_return": value * steps / 40_000}
                                         for steps in (10_000, 20_000, 40_000)]
            elif algo == "dagger":
                result["data"] = {"expert_labels": 40_000, "env_steps": 40_000}
                result["rounds"] = [{"data": {"expert_labels": 10_000 * (i + 1)},
                                     "eval": {"normalized_return": value * (i + 1) / 4}} for i in range(4)]
            _write_run(root, name, result, {"algo": {"name": algo}, "seed": seed})


SYNTHETIC_RUNS = {"nonmarkov_memory": _nonmarkov_memory, "nonmarkov_history": _nonmarkov_history,
                  "nonmarkov_copycat": _nonmarkov_copycat, "adversarial": _adversarial}
"""Name -> writer of a fixed folder of finished runs (``results.json`` and ``.hydra/config.yaml``
each): inputs for the analysis scripts whose tables read only these files."""

# The analysis scripts' budgets are those of their tests under tests/analysis/.
OBSTACLE_RUNS = ("env=point_mass_obstacle", "data.num_demos=2", "data.val_episodes=1", "train.steps=20",
                 "train.val_every=0", "eval.episodes=2", "logger=none", "train.progress=false", "train.threads=1",
                 "policy.num_cells=[32]", "policy=gaussian,mog,cvae")
DRIFT_RUNS = ("env=point_mass_easy", "algo.rounds=2", "algo.labels_per_round=200", "algo.episode_steps=100",
              "algo.steps_per_round=30", "eval.episodes=2", "logger=none", "train.progress=false", "train.threads=1",
              "policy=deterministic", "policy.num_cells=[32]", "algo=bc,dagger")
PAGE = ("--doc", "{doc}", "--png", "{png}")

ANALYSIS_CASES: tuple[Case, ...] = (
    Case("analysis_compounding_chain", "compounding_error.py",
         ("chain", "--rollouts", "500", "--bootstrap", "50", "--steps", "300", *PAGE), kind="analysis"),
    Case("analysis_compounding_dmcontrol", "compounding_error.py",
         ("dmcontrol", "{runs}", "--episodes", "2", "--held-out", "2", "--bootstrap", "20", "--within", "10", *PAGE),
         kind="analysis", runs=DRIFT_RUNS),
    Case("analysis_multimodal_obstacle", "multimodal.py",
         ("obstacle", "{runs}", *PAGE, "--figure-episodes", "2", "--samples", "50"), kind="analysis",
         runs=OBSTACLE_RUNS),
    *(Case(f"analysis_nonmarkov_{study}", "nonmarkov.py", (study, "{runs}", *PAGE), kind="analysis",
           inputs=f"nonmarkov_{study}") for study in ("memory", "history", "copycat")),
    Case("analysis_adversarial", "adversarial.py", ("{runs}", *PAGE), kind="analysis", inputs="adversarial"),
)
"""The analysis scripts on tiny inputs: tiny real runs where the script reads checkpoints, a fixed
set of run folders (:data:`SYNTHETIC_RUNS`) where it reads only results and configs."""

CASES = (*CASES, *ANALYSIS_CASES)


def select_cases(only: str | None = None, cases: Iterable[Case] = CASES) -> list[Case]:
    """The cases whose name contains ``only`` (all when ``None``).

    Raises:
        BehaviourError: when no case matches, naming the valid names.
    """
    cases = list(cases)
    chosen = [c for c in cases if only is None or only in c.name]
    if not chosen:
        raise BehaviourError(f"--only {only!r} matches no case; cases: {', '.join(c.name for c in cases)}")
    return chosen


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "WANDB_MODE": "offline",
            "WANDB_SILENT": "true"}


def _check(proc: subprocess.CompletedProcess, case: Case) -> None:
    if proc.returncode != 0:
        tail = (proc.stderr or "").strip().splitlines()[-1:] or ["no output"]
        raise BehaviourError(f"case {case.name}: {case.script} exited {proc.returncode}: {tail[0]}")


def _run(cmd: list[str], case: Case, cwd: Path, timeout: float) -> None:
    proc = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)
    _check(proc, case)


def _read_json(path: Path, case: Case) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BehaviourError(f"case {case.name}: cannot read {path.name}: {exc}") from None


def _kill_after_first_round(cmd: list[str], case: Case, folder: Path, timeout: float) -> None:
    state = folder / "run" / "interactive" / "state.pt"
    proc = subprocess.Popen(cmd, cwd=folder, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + timeout
    try:
        while proc.poll() is None and not state.is_file() and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
    if (folder / "run" / "results.json").exists() or not state.is_file():
        raise BehaviourError(f"case {case.name}: the run ended or stalled before it could be killed")


def _collect_metrics(folder: Path, case: Case) -> dict[str, Any]:
    data = folder / "dataset"
    meta = _read_json(data / "metadata.json", case)
    metrics = extract_metrics({k: v for k, v in meta.items() if k != "tensors"})
    for entry in meta.get("tensors", []):
        name = ".".join(entry["key"])
        metrics[f"tensors/{name}/sha256"] = hashlib.sha256((data / "tensors" / entry["file"]).read_bytes()).hexdigest()
        metrics[f"tensors/{name}/shape"] = "x".join(map(str, entry["shape"]))
        metrics[f"tensors/{name}/dtype"] = entry["dtype"]
    return dict(sorted(metrics.items()))


def _aggregate_metrics(folder: Path, case: Case, timeout: float) -> dict[str, Any]:
    sweep = folder / "sweep"
    metrics: dict[str, Any] = {}
    for path in sorted(sweep.rglob("results.json")):
        job = path.parent.relative_to(sweep).as_posix()
        metrics.update({f"jobs/{job}/{k}": v for k, v in extract_metrics(_read_json(path, case)).items()})
    _run([sys.executable, str(SCRIPTS / "aggregate.py"), str(sweep), "--out", str(folder / "summary")],
         case, folder, timeout)
    summary = folder / "summary"
    if not (summary / "summary.md").is_file():
        raise BehaviourError(f"case {case.name}: aggregate.py wrote no summary.md")
    metrics.update(extract_metrics(_read_json(summary / "summary.json", case), prefix="summary"))
    # The printed table too, row by row, exactly as written.
    rows = [line for line in (summary / "summary.md").read_text().splitlines()
            if line.startswith("|") and "---" not in line]
    for i, row in enumerate(rows):
        metrics[f"summary_table/{i}"] = row
    return dict(sorted(metrics.items()))


_NUMBER = re.compile(r"[-+]?(?:\d[\d,]*\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|\bnan\b|\binf\b")


def _numbers(text: str) -> list[float]:
    return [float(token.replace(",", "")) for token in _NUMBER.findall(text)]


def _cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def section_metrics(text: str) -> dict[str, Any]:
    """The numbers of a generated page section, outside its code blocks.

    Each table row gives its first cell and every cell that holds words besides numbers (the
    row's labels), as written, and every number of its other cells, under ``table<t>/<row>/<column header>[/<k>]``; columns whose header
    names a time (``minutes per run``) are left out. Each other line gives its numbers under
    ``text/<line>/<k>``, except lines that name a time or a file.

    Args:
        text: the markdown.

    Returns:
        A flat mapping, keys sorted.
    """
    out: dict[str, Any] = {}
    header: list[str] | None = None
    tables, row, fenced = -1, 0, False
    for i, line in enumerate(text.splitlines()):
        if line.startswith("```"):
            fenced = not fenced
            continue
        if fenced:
            continue
        if not line.startswith("|"):
            header = None
            lowered = line.lower()
            if not any(word in lowered for word in ("minute", "second", "time", "![", ".png")):
                out.update({f"text/{i}/{k}": v for k, v in enumerate(_numbers(line))})
            continue
        if header is None:
            header, tables, row = _cells(line), tables + 1, 0
            continue
        if set(line) <= set("|-: "):
            continue
        cells = _cells(line)
        out[f"table{tables}/{row}/{header[0]}"] = cells[0]
        for column, cell in zip(header[1:], cells[1:]):
            if _is_timing(column) or "minute" in column:
                continue
            values = _numbers(cell)
            if re.search(r"[a-zA-Z]", _NUMBER.sub("", cell)):  # a label such as "history k=4", kept as written
                out[f"table{tables}/{row}/{column}"] = cell
                continue
            keys = [f"table{tables}/{row}/{column}"] if len(values) == 1 else \
                [f"table{tables}/{row}/{column}/{k}" for k in range(len(values))]
            out.update(zip(keys, values))
        row += 1
    return dict(sorted(out.items()))


def _analysis_metrics(folder: Path, case: Case, timeout: float) -> dict[str, Any]:
    runs = folder / "runs"
    if case.runs:
        _run([sys.executable, str(SCRIPTS / "train.py"), "-m", *case.runs, f"hydra.sweep.dir={runs}"],
             case, folder, timeout)
    if case.inputs is not None:
        runs.mkdir()
        SYNTHETIC_RUNS[case.inputs](runs)
    page = folder / "page.md"
    page.write_text("# Results\n")
    _run(case.command(folder), case, folder, timeout)
    metrics = section_metrics(page.read_text())
    if not metrics:
        raise BehaviourError(f"case {case.name}: {case.script} wrote no numbers into {page.name}")
    return metrics


def run_case(case: Case, *, timeout: float = 600.0) -> dict[str, Any]:
    """Run one case in a fresh temporary folder and return its metrics.

    Args:
        case: the case.
        timeout: seconds allowed to each subprocess.

    Returns:
        The flat metrics (:func:`extract_metrics` of its ``results.json``; for ``collect``
        the dataset's metadata numbers and a SHA-256 of each tensor file; for ``aggregate``
        each job's metrics and the rows of the summary table; for ``analysis`` the
        :func:`section_metrics` of the page section the script wrote).

    Raises:
        BehaviourError: when a subprocess fails, in one line naming the case.
    """
    with tempfile.TemporaryDirectory(prefix=f"behaviour_{case.name}_") as tmp:
        folder = Path(tmp)
        cmd = case.command(folder)
        try:
            if case.kind == "analysis":
                return _analysis_metrics(folder, case, timeout)
            if case.kind == "resume":
                _kill_after_first_round(cmd, case, folder, timeout)
            _run(cmd, case, folder, timeout)
        except subprocess.TimeoutExpired:
            raise BehaviourError(f"case {case.name}: {case.script} ran past {timeout:.0f} s") from None
        if case.kind == "collect":
            return _collect_metrics(folder, case)
        if case.kind == "aggregate":
            return _aggregate_metrics(folder, case, timeout)
        return extract_metrics(_read_json(folder / "run" / "results.json", case))


def run_cases(cases: Iterable[Case], *, jobs: int = 1, timeout: float = 600.0):
    """Run cases ``jobs`` at a time; yield ``(case, metrics or BehaviourError, seconds)`` in order."""

    def one(case: Case):
        start = time.perf_counter()
        try:
            result: dict[str, Any] | BehaviourError = run_case(case, timeout=timeout)
        except BehaviourError as exc:
            result = exc
        return case, result, time.perf_counter() - start

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        yield from pool.map(one, cases)


def default_record_path() -> Path:
    """``tests/behaviour/recorded.json`` of this checkout."""
    return ROOT / "tests" / "behaviour" / "recorded.json"


def record_payload(metrics: Mapping[str, Mapping[str, Any]], cases: Iterable[Case] = CASES) -> dict[str, Any]:
    """The JSON document of a record: each case's command (without folders), its inputs and metrics."""
    by_name = {c.name: c for c in cases}
    return {
        "format": 1,
        "tolerance": {"rtol": RTOL, "atol": ATOL},
        "cases": {name: {"script": by_name[name].script, "kind": by_name[name].kind,
                         "args": list(by_name[name].args),
                         **({"runs": list(by_name[name].runs)} if by_name[name].runs else {}),
                         **({"inputs": by_name[name].inputs} if by_name[name].inputs else {}),
                         "metrics": dict(values)}
                  for name, values in metrics.items()},
    }


def load_record(path: Path) -> dict[str, dict[str, Any]]:
    """Case name -> recorded metrics, from a record file.

    Raises:
        BehaviourError: for a missing or malformed record, in one line naming the file.
    """
    try:
        doc = json.loads(Path(path).read_text())
        return {name: dict(entry["metrics"]) for name, entry in doc["cases"].items()}
    except FileNotFoundError:
        raise BehaviourError(f"record {path} does not exist; run: python scripts/behaviour.py record") from None
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise BehaviourError(f"record {path} is not a behaviour record: {exc}") from None


FAILING = ("DIFFERS", "missing", "failed")


def record(*, only: str | None, out: Path, jobs: int, timeout: float) -> int:
    """Runs the cases (those whose name contains ``only``) and writes their metrics to ``out``.

    Prints one line per case; with ``only``, the other cases' record is kept. Returns the
    exit status: 1 when a case failed (the record is then left as it was), else 0.
    """
    cases = select_cases(only)
    kept = load_record(out) if only and out.is_file() else {}
    metrics, failed = dict(kept), 0
    for case, result, seconds in run_cases(cases, jobs=jobs, timeout=timeout):
        if isinstance(result, BehaviourError):
            failed += 1
            print(f"{case.name}: failed ({seconds:.1f} s): {result}", flush=True)
            continue
        metrics[case.name] = result
        print(f"{case.name}: recorded {len(result)} values ({seconds:.1f} s)", flush=True)
    if failed:
        print(f"{failed} of {len(cases)} cases failed; {out} left as it was")
        return 1
    atomic_write_json(record_payload(metrics), out)
    print(f"recorded {len(cases)} cases in {out}")
    return 0


def compare(*, only: str | None, record_path: Path, jobs: int, timeout: float) -> int:
    """Reruns the cases and prints how each stands against the record at ``record_path``.

    Returns the exit status: 1 when a case differs, is missing from the record or fails, else 0.
    """
    recorded = load_record(record_path)
    cases = select_cases(only)
    counts: Counter = Counter()
    for case, result, seconds in run_cases(cases, jobs=jobs, timeout=timeout):
        if isinstance(result, BehaviourError):
            counts["failed"] += 1
            print(f"{case.name}: failed ({seconds:.1f} s): {result}", flush=True)
            continue
        comparison = classify(case.name, recorded.get(case.name), result)
        counts[comparison.status] += 1
        print(f"{comparison.line(case.name)} ({seconds:.1f} s)", flush=True)
    order = ("same", "close", "expected difference", "DIFFERS", "missing", "failed")
    print(f"{len(cases)} cases: " + ", ".join(f"{counts[k]} {k}" for k in order))
    return 1 if any(counts[k] for k in FAILING) else 0
