"""Wall time of the interactive preset on one task, this code beside another commit's.

Runs ``scripts/train.py -m +experiment=interactive`` restricted to one task (six
algorithms x five seeds, the preset's launcher: two jobs at a time, one thread
each) once with a checkout of ``--baseline COMMIT`` (a temporary ``git worktree``)
and once with this checkout, one after the other on the same machine, each with an
empty cache folder. Prints both wall times and checks that every job's metrics
(the final evaluation and every round's, the references, the data counts) are the
same.

Usage:
    python benchmarks/bench_preset.py --baseline 7619d89 --task cartpole_swingup
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from checkout import checkout
from torchrl_il.io import write_doc_section

ROOT = Path(__file__).resolve().parents[1]


def sweep(src: Path, out: Path, task: str, cache: Path) -> float:
    """Runs the preset from the checkout ``src`` into ``out``; returns the wall seconds."""
    env = dict(os.environ, PYTHONPATH=str(src), TORCHRL_IL_CACHE=str(cache))
    command = [sys.executable, str(src / "scripts" / "train.py"), "-m", "+experiment=interactive",
               f"hydra.sweeper.params.env={task}", f"hydra.sweep.dir={out}", "logger=none",
               # the final evaluation's episodes before they became 30: a baseline from before does the same work
               "eval.episodes=10"]
    start = time.time()
    done = subprocess.run(command, env=env, cwd=src, capture_output=True, text=True)
    wall = time.time() - start
    if done.returncode != 0:
        errors = [line for line in done.stderr.splitlines() if "error" in line.lower()] or done.stderr.splitlines()
        raise SystemExit(f"the sweep of {src} failed (exit {done.returncode}):\n" + "\n".join(errors[-20:]))
    return wall


def job_metrics(out: Path) -> dict[str, dict]:
    """Each job's metrics that must not change, by job folder."""
    def evals(e: dict) -> dict:
        return {k: e[k] for k in ("return_mean", "return_std", "normalized_return", "disagreement_rate")}
    jobs = {}
    for path in sorted(out.glob("*/results.json")):
        r = json.loads(path.read_text())
        jobs[path.parent.name] = {"eval": evals(r["eval"]), "rounds": [evals(x["eval"]) for x in r["rounds"]],
                                  "expert": r["expert"], "random": r["random"], "data": r["data"]}
    return jobs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="a commit of this repository to compare against")
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--doc", default=None, help="also write the output as a section of this page")
    parser.add_argument("--work", type=Path, default=None, help="keep the sweeps in this folder (default: temporary)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) if args.work is None else args.work.resolve()
        work.mkdir(parents=True, exist_ok=True)
        with checkout(args.baseline, work / "baseline") as baseline:
            before = sweep(baseline, work / "before", args.task, work / "cache-before")
            now = sweep(ROOT, work / "now", args.task, work / "cache-now")
        old, new = job_metrics(work / "before"), job_metrics(work / "now")
    same = old == new and len(new) > 0
    lines = [f"$ python scripts/train.py -m +experiment=interactive hydra.sweeper.params.env={args.task} logger=none "
             "eval.episodes=10",
             f"{len(new)} jobs (6 algorithms x 5 seeds), 2 at a time, 1 thread each",
             f"  before (commit {args.baseline}): {before / 60:6.1f} min",
             f"  now:                    {now / 60:6.1f} min   {before / now:.2f}x faster",
             f"same metrics in every job (final and per-round evaluations, references, data): "
             f"{'yes' if same else 'NO'}",
             f"nproc: {os.cpu_count()}, load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}"]
    if not same:
        differing = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        lines.append(f"jobs that differ: {', '.join(differing)}")
    print("\n".join(lines))
    if args.doc:
        command = f"python benchmarks/bench_preset.py --baseline {args.baseline} --task {args.task}"
        write_doc_section(args.doc, "interactive-preset", "\n".join(
            ["## The interactive preset on one task", "", "```", f"$ {command}", *lines, "```"]))
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
