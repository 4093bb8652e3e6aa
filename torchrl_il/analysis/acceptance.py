"""What a user gets with the defaults: runs with no preset on the acceptance seeds, and the verdicts.

Each :class:`Check` is one multirun of ``scripts/train.py`` with nothing but a task, an
algorithm and a budget named, on run seeds 0-9 (the seeds the tables use) and the
default evaluation seeds, and a rule its runs must pass:

- ``dagger``: on each scripted task and seed, DAgger reaches and holds 0.95 normalized
  return (:func:`~torchrl_il.evaluation.rounds.labels_to_reach`) within 10k labels; the
  runs go on to 20k labels so that each hold is confirmed over as long again.
- ``dagger_locomotion``: at 20k labels on each locomotion task, the mean final normalized
  return over the seeds at least 0.95 and every seed at least 0.9.
- ``bc``: BC from 25 demonstrations at least 0.8 (the mean over seeds) on at least 4 of
  the 6 scripted tasks, on seeds 0-4 and again on seeds 5-9.
- ``labels``: BC in rounds (the expert drives, the same learner, gradient steps per label
  and rounds of labels as DAgger) on to 30k labels, three times DAgger's budget, against
  the ``dagger`` check's runs: on at least two tasks DAgger's median labels to reach and
  hold 0.95 are at most a third of BC's. BC's labels are a lower bound where its hold is
  not confirmed (it may hold later) and 30k where it never holds, so a pass is never
  flattered by censoring.

``python scripts/sweep_defaults.py acceptance --checks dagger,bc,labels`` runs them (resumable,
under ``multirun/acceptance/<check>``) and prints the verdicts.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from torchrl_il.evaluation.aggregate import confidence_interval
from torchrl_il.io import atomic_write_json
from torchrl_il.evaluation.rounds import labels_to_reach
from torchrl_il.sweeps import read_sweep

__all__ = ["CHECKS", "Check", "acceptance_command", "acceptance_report", "check_names", "run_check", "summarize_check"]

ACCEPTANCE_SEEDS = tuple(range(10))
HALVES = ((0, 1, 2, 3, 4), (5, 6, 7, 8, 9))


@dataclass(frozen=True)
class Check:
    """One acceptance multirun: the algorithm, its tasks, its budget overrides and its rule."""

    name: str
    algo: str
    tasks: tuple[str, ...]
    budget: tuple[str, ...]
    rule: str


CHECKS = {
    "dagger": Check("dagger", "dagger", ("cartpole_swingup", "pendulum_swingup", "reacher_easy", "reacher_hard"),
                    ("algo.rounds=20",), "reaches and holds 0.95 within 10k labels on every seed (confirmed to 20k)"),
    "dagger_locomotion": Check("dagger_locomotion", "dagger", ("cheetah_run", "walker_walk"), ("algo.rounds=20",),
                               "at 20k labels: mean over seeds at least 0.95, every seed at least 0.9"),
    "bc": Check("bc", "bc", ("cartpole_balance", "cartpole_swingup", "pendulum_swingup", "point_mass_easy",
                             "reacher_easy", "reacher_hard"), ("data.num_demos=25",),
                "at least 0.8 on at least 4 of the 6 tasks, on seeds 0-4 and on seeds 5-9"),
    "labels": Check("labels", "bc", ("cartpole_swingup", "pendulum_swingup", "reacher_easy", "reacher_hard"),
                    ("algo.rounds=30",), "on at least two tasks DAgger reaches and holds 0.95 with at most a third "
                    "of the labels BC in rounds needs (BC run to 30k labels, seeds 0-4)"),
}
#: The seeds of the ``labels`` check (BC in rounds is run on these; DAgger's holds are the ``dagger`` check's).
LABELS_SEEDS = (0, 1, 2, 3, 4)
#: BC in rounds runs to this many labels: three times DAgger's default budget.
LABELS_BUDGET = 30_000


def acceptance_command(check: Check, root: Path, seeds: tuple[int, ...] = ACCEPTANCE_SEEDS) -> list[str]:
    """The multirun of one check: the defaults, its budget, every task and seed, 2 jobs at a time."""
    return [sys.executable, "scripts/train.py", "-m", f"algo={check.algo}", *check.budget,
            f"env={','.join(check.tasks)}", f"seed={','.join(map(str, seeds))}", "logger=none",
            "train.progress=false", "train.threads=1", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
            f"hydra.sweep.dir={root / check.name}", "hydra.sweep.subdir=${env.name}_s${seed}"]


def _seeds(check: Check) -> tuple[int, ...]:
    return LABELS_SEEDS if check.name == "labels" else ACCEPTANCE_SEEDS


def run_check(check: Check, root: Path, cwd: Path | None = None) -> None:
    """Runs (or resumes) one check's multirun."""
    done = subprocess.run(acceptance_command(check, root, _seeds(check)), cwd=cwd)
    if done.returncode != 0:
        raise RuntimeError(f"the acceptance runs of {check.name} failed (exit {done.returncode})")


def _summary_of(results: dict) -> dict:
    """What the verdicts read of one run's ``results.json``."""
    out = {"task": results["task"], "seed": int(results["seed"]),
           "eval": {"normalized_return": results["eval"]["normalized_return"]}}
    if "rounds" in results:
        out["rounds"] = [{"eval": {"normalized_return": r["eval"]["normalized_return"]},
                          "data": {"expert_labels": r["data"]["expert_labels"]}} for r in results["rounds"]]
    return out


def _runs(check: Check, root: Path, summaries: Path | None = None) -> dict[str, dict[int, dict]]:
    """Each task's runs by seed: the check's summary in ``summaries`` where kept, then the
    finished runs under ``root`` (which replace the summary's)."""
    runs: dict[str, dict[int, dict]] = defaultdict(dict)
    kept = summaries / f"{check.name}.json" if summaries is not None else None
    if kept is not None and kept.is_file():
        for r in json.loads(kept.read_text())["runs"]:
            runs[r["task"]][int(r["seed"])] = r
    if not (root / check.name).is_dir():
        return runs  # not started: every row says how many runs it lacks
    for run in read_sweep(root / check.name, require=False).run_dirs:
        r = run.results
        runs[r["task"]][int(r["seed"])] = _summary_of(r)
    return runs


def summarize_check(check: Check, root: Path, summaries: Path) -> Path | None:
    """Keeps what the verdicts read of a check's runs as ``summaries/<check>.json``, once every
    run of the check has finished (a partial sweep never replaces a complete summary)."""
    if not (root / check.name).is_dir():
        return None
    runs = [_summary_of(run.results) for run in read_sweep(root / check.name, require=False).run_dirs]
    if len(runs) < len(check.tasks) * len(_seeds(check)):
        return None
    path = summaries / f"{check.name}.json"
    atomic_write_json({"check": check.name, "runs": sorted(runs, key=lambda r: (r["task"], r["seed"]))}, path)
    return path


def _verdict(ok: bool) -> str:
    return "pass" if ok else "FAIL"


def acceptance_report(check: Check, root: Path, summaries: Path | None = None) -> str:
    """Markdown: per task and seed what the rule reads, and whether the check passes (from the
    runs under ``root``, and the kept summaries in ``summaries`` where a run is not there)."""
    runs = _runs(check, root, summaries)
    lines = [f"### `{check.name}`: {check.rule}", "",
             "$ python " + " ".join(a for a in acceptance_command(check, Path("multirun/acceptance"), _seeds(check))[1:]
                                    if not a.startswith(("train.progress", "train.threads", "hydra"))), ""]
    if check.name == "labels":
        return "\n".join(lines + _labels_report(check, runs, _runs(CHECKS["dagger"], root, summaries))) + "\n"
    if check.name == "bc":
        header = ["task", *(f"seeds {h[0]}-{h[-1]}: mean [95% CI]" for h in HALVES)]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        passed = {h: 0 for h in HALVES}
        for task in check.tasks:
            cells = []
            for half in HALVES:
                values = [runs[task][s]["eval"]["normalized_return"] for s in half if s in runs[task]]
                if len(values) < len(half):
                    cells.append(f"{len(values)} of {len(half)} runs")
                    continue
                mean, hw = confidence_interval(values)
                passed[half] += mean >= 0.8
                cells.append(f"{mean:.3f} [{mean - hw:.3f}, {mean + hw:.3f}]")
            lines.append(f"| {task} | " + " | ".join(cells) + " |")
        lines += ["", "; ".join(f"seeds {h[0]}-{h[-1]}: {passed[h]} of {len(check.tasks)} tasks at 0.8 or more "
                                f"({_verdict(passed[h] >= 4)})" for h in HALVES)]
        return "\n".join(lines) + "\n"
    header = ["task", "final normalized return: mean [min, max]",
              "labels to reach and hold 0.95 per seed", "verdict"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    verdicts = []
    for task in check.tasks:
        mine = [runs[task][s] for s in ACCEPTANCE_SEEDS if s in runs[task]]
        if len(mine) < len(ACCEPTANCE_SEEDS):
            lines.append(f"| {task} | {len(mine)} of {len(ACCEPTANCE_SEEDS)} runs | | |")
            verdicts.append(False)
            continue
        finals = [r["eval"]["normalized_return"] for r in mine]
        holds = [labels_to_reach(r, 0.95) for r in mine]
        if check.name == "dagger":
            ok = all(h.confirmed and h.labels <= 10_000 for h in holds)
        else:
            ok = sum(finals) / len(finals) >= 0.95 and min(finals) >= 0.9
        verdicts.append(ok)
        lines.append(f"| {task} | {sum(finals) / len(finals):.3f} [{min(finals):.3f}, {max(finals):.3f}] | "
                     f"{' '.join(str(h) for h in holds)} | {_verdict(ok)} |")
    lines += ["", f"{sum(verdicts)} of {len(check.tasks)} tasks pass ({_verdict(all(verdicts))}). "
              "A hold in parentheses was not confirmed (the run did not go on to twice its labels); "
              "`-`: the last round is below 0.95."]
    return "\n".join(lines) + "\n"


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else (ordered[mid - 1] + ordered[mid]) / 2


def _labels_report(check: Check, bc: dict[str, dict[int, dict]], dagger: dict[str, dict[int, dict]]) -> list[str]:
    """Per task: each algorithm's holds per seed, the medians and their ratio, and the verdict."""
    header = ["task", "DAgger: labels to reach and hold 0.95 per seed", "BC in rounds: per seed",
              "median DAgger", "median BC (at least)", "BC / DAgger", "verdict"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    passed = 0
    for task in check.tasks:
        missing = [s for s in LABELS_SEEDS if s not in bc[task] or s not in dagger[task]]
        if missing:
            lines.append(f"| {task} | {len(LABELS_SEEDS) - len(missing)} of {len(LABELS_SEEDS)} seeds of both | "
                         "| | | | |")
            continue
        d_holds = [labels_to_reach(dagger[task][s], 0.95) for s in LABELS_SEEDS]
        b_holds = [labels_to_reach(bc[task][s], 0.95) for s in LABELS_SEEDS]
        # DAgger's labels count only where its hold is confirmed; BC's are a lower bound.
        d_need = _median([h.labels if h.confirmed else math.inf for h in d_holds])
        b_need = _median([min(h.labels, LABELS_BUDGET) for h in b_holds])
        ok = math.isfinite(d_need) and 3 * d_need <= b_need
        passed += ok
        ratio = b_need / d_need if math.isfinite(d_need) else math.nan
        at_least = "at least " if any(not h.confirmed for h in b_holds) else ""
        lines.append(f"| {task} | {' '.join(map(str, d_holds))} | {' '.join(map(str, b_holds))} | {d_need:.0f} | "
                     f"{b_need:.0f} | {at_least}{ratio:.1f} | {_verdict(ok)} |")
    lines += ["", f"{passed} of {len(check.tasks)} tasks with DAgger at a third of BC's labels or less "
              f"({_verdict(passed >= 2)}). BC's `-`: no hold by {LABELS_BUDGET} labels, counted as {LABELS_BUDGET}."]
    return lines


def check_names(text: str | None) -> list[Check]:
    """The checks named in a comma-separated list (all by default), refusing unknown names."""
    names = text.split(",") if text else list(CHECKS)
    unknown = [n for n in names if n not in CHECKS]
    if unknown:
        raise ValueError(f"unknown check {unknown[0]!r}; valid checks: {', '.join(CHECKS)}")
    return [CHECKS[n] for n in names]
