"""Where the wall time of one default DAgger run goes, beside the same run of another checkout.

Runs ``scripts/train.py env=cartpole_swingup algo=dagger seed=0 logger=none`` (the
defaults otherwise, one torch thread) in a fresh process, and splits its wall time
into start-up (interpreter, imports, Hydra, until the run starts), environment
builds, collection, training, evaluation (the reference runs included), saving
(checkpoints, rounds, results) and the rest. Each phase is the time spent inside the
library functions that do it, less the time of other phases nested in them, so the
phases add up to the wall time. A single run evaluates in a worker process on the
spare core (``eval.background``); its evaluation phase is the time the run's own
process spends evaluating or waiting for the worker, and the column ``no worker``
runs every evaluation in the run's process.

With ``--baseline COMMIT`` (checked out for the run in a temporary ``git worktree``)
or ``--baseline-src DIR`` (a checkout of another commit) the same run of that code is
measured in the same invocation, on the same machine, and the two runs' metrics are compared
(``results.json``: the final evaluation and every round's). Reference evaluations
are cached on disk (:mod:`torchrl_il.evaluation.reference`): the current code runs
with an empty cache (the first job of a sweep) and again with the cache it filled
(every later job).

Usage:
    python benchmarks/bench_run.py --baseline 7619d89
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

from checkout import checkout
from torchrl_il.io import write_doc_section

ROOT = Path(__file__).resolve().parents[1]
# eval.episodes=10: the final evaluation's episodes before they became 30, so that a
# baseline from before then does the same work.
OVERRIDES = ["env=cartpole_swingup", "algo=dagger", "seed=0", "logger=none", "train.threads=1",
             "train.progress=false", "eval.episodes=10"]
PHASES = ("start-up", "env builds", "collection", "training", "evaluation", "saving", "other")

# Which library functions make up each phase; a name missing from a checkout is skipped.
INSTRUMENTED = {
    "env builds": ["torchrl_il.envs.batched:BatchedDMControlEnv.__init__",
                   "torchrl_il.envs.batched:BatchedDMControlEnv._set_seed",
                   "torchrl_il.envs.batched:BatchedDMControlEnv.reseed",
                   "torchrl_il.envs.make:make_env"],
    "collection": ["torchrl_il.collectors.rollouts:collect_rollouts",
                   "torchrl_il.collectors.demonstrations:collect_demonstrations",
                   "torchrl_il.collectors.corrective:collect_corrective"],
    "training": ["torchrl_il.trainers.bc:BCTrainer.train"],
    # In the run's process: evaluating, and waiting for the evaluation worker.
    "evaluation": ["torchrl_il.evaluation.evaluate:evaluate", "torchrl_il.evaluation.background:Evaluation.result"],
    "saving": ["torchrl_il.trainers.checkpoint:save_checkpoint", "torchrl_il.trainers.bc:BCTrainer.save",
               "torchrl_il.data.aggregation:RoundStore.write_round", "torchrl_il.data.aggregation:RoundStore.commit",
               "torchrl_il.io:atomic_write_json"],
}

# The child: instruments the library, then runs scripts/train.py as __main__.
CHILD = r'''
import functools, importlib, json, os, runpy, sys, time
from collections import defaultdict
started = time.time()
src = os.environ["BENCH_SRC"]
sys.path.insert(0, src)
acc, stack, clock = defaultdict(float), ["start-up"], [time.perf_counter()]

def switch(push=None):
    now = time.perf_counter()
    acc[stack[-1]] += now - clock[0]
    clock[0] = now
    if push is None:
        stack.pop()
    else:
        stack.append(push)

def timed(phase, fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        switch(phase)
        try:
            return fn(*args, **kwargs)
        finally:
            switch()
    return wrapper

import torchrl_il.cli, torchrl_il.experiment  # noqa: E401  (the package, as the script loads it)
replaced = {}
for phase, names in json.loads(os.environ["BENCH_PHASES"]).items():
    for name in names:
        module_name, qualname = name.split(":")
        try:
            owner = importlib.import_module(module_name)
        except ImportError:
            continue
        *path, attr = qualname.split(".")
        for part in path:
            owner = getattr(owner, part, None)
        if owner is None or not hasattr(owner, attr):
            continue
        original = getattr(owner, attr)
        wrapped = timed(phase, original)
        setattr(owner, attr, wrapped)
        replaced[id(original)] = wrapped
for module in list(sys.modules.values()):  # names imported elsewhere, from torchrl_il.x import f
    if getattr(module, "__name__", "").startswith("torchrl_il"):
        for attr, value in list(vars(module).items()):
            if id(value) in replaced and not isinstance(value, type):
                setattr(module, attr, replaced[id(value)])
run = torchrl_il.experiment.run

def run_timed(*args, **kwargs):
    switch("other")
    try:
        return run(*args, **kwargs)
    finally:
        switch()
        with open(os.environ["BENCH_OUT"], "w") as f:
            json.dump({"started": started, "phases": dict(acc)}, f)

torchrl_il.experiment.run = run_timed
torchrl_il.cli.run = run_timed
sys.argv = [os.path.join(src, "scripts", "train.py"), *json.loads(os.environ["BENCH_ARGS"])]
runpy.run_path(sys.argv[0], run_name="__main__")
'''


def measure(src: Path, work: Path, name: str, cache: Path, extra: tuple[str, ...] = ()) -> dict:
    """One run of the checkout at ``src``: its phases, wall time and results."""
    run_dir, out = work / name, work / f"{name}.json"
    env = dict(os.environ, BENCH_SRC=str(src), BENCH_OUT=str(out), BENCH_PHASES=json.dumps(INSTRUMENTED),
               BENCH_ARGS=json.dumps([*OVERRIDES, *extra, f"hydra.run.dir={run_dir}"]), TORCHRL_IL_CACHE=str(cache),
               OMP_NUM_THREADS="1", PYTHONPATH=str(src))
    env.pop("TORCHINDUCTOR_CACHE_DIR", None)
    start = time.time()
    subprocess.run([sys.executable, "-c", CHILD], env=env, check=True, capture_output=True, text=True)
    wall = time.time() - start
    report = json.loads(out.read_text())
    phases = dict(report["phases"])
    # The interpreter's own start, before the child's first line, is start-up too;
    # what follows the run (the process exiting) is the rest.
    phases["start-up"] = phases.get("start-up", 0.0) + report["started"] - start
    phases["other"] = phases.get("other", 0.0) + wall - sum(phases.values())
    results = json.loads((run_dir / "results.json").read_text())
    return {"wall": wall, "phases": phases, "results": results}


def metrics(results: dict) -> dict:
    """What must not change: the final evaluation and every round's, the references, the data counts."""
    def evals(e: dict) -> dict:
        return {k: e[k] for k in ("return_mean", "return_std", "normalized_return", "disagreement_rate")}
    return {"eval": evals(results["eval"]), "rounds": [evals(r["eval"]) for r in results["rounds"]],
            "expert": results["expert"], "random": results["random"], "data": results["data"],
            "eval_sample": evals(results["eval_sample"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", help="a commit of this repository to compare against")
    parser.add_argument("--baseline-src", type=Path, help="a checkout of the code to compare against")
    parser.add_argument("--doc", default=None, help="also write the output as a section of this page")
    parser.add_argument("--repeats", type=int, default=1,
                        help="measure every column this many times, in turn, and report the median run")
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as stack:
        work, cache = Path(tmp), Path(tmp) / "cache"
        if args.baseline is not None:
            args.baseline_src = stack.enter_context(checkout(args.baseline, work / "baseline"))
        for r in range(args.repeats):  # the columns in turn, so that a slow spell of the machine hits them all
            def add(name: str, src: Path, tag: str, folder: Path, extra: tuple[str, ...] = ()) -> None:
                if r > 0 and "cold" in name:  # a cold column starts from an empty cache every time
                    shutil.rmtree(folder / ("inductor" if "compiled" in name else "references"), ignore_errors=True)
                runs.setdefault(name, []).append(measure(src, work, f"{tag}-{r}", folder, extra))

            if args.baseline_src is not None:
                shutil.rmtree(cache / "before", ignore_errors=True)
                add("before", args.baseline_src.resolve(), "before", cache / "before")
            add("now, cold cache", ROOT, "cold", cache / "now")
            add("now, warm cache", ROOT, "warm", cache / "now")
            # Every evaluation in the run's process, as before: what the worker on the spare core gives.
            add("no worker, warm", ROOT, "no-worker", cache / "now", ("eval.background=never",))
            # train.compile=true, first with an empty compile cache, then with the one it filled.
            add("compiled, cold", ROOT, "compiled-cold", cache / "now", ("train.compile=true",))
            add("compiled, warm", ROOT, "compiled-warm", cache / "now", ("train.compile=true",))
    # Each column: its run of median wall time.
    columns = {name: sorted(measured, key=lambda c: c["wall"])[len(measured) // 2] for name, measured in runs.items()}
    lines = [] if args.baseline is None else [f"before: commit {args.baseline}"]
    if args.repeats > 1:
        lines.append(f"{args.repeats} runs of each column, in turn; the run of median wall time is shown "
                     "(all walls: " + "; ".join(f"{name} " + " ".join(f"{c['wall']:.1f}" for c in measured)
                                                 for name, measured in runs.items()) + ")")
    lines.append("wall seconds by phase of this run, one process per column:")
    lines.append(f"  python scripts/train.py {' '.join(OVERRIDES)}")
    lines.append(f"{'phase':12s}" + "".join(f"{name:>18s}" for name in columns))
    for phase in PHASES:
        lines.append(f"{phase:12s}" + "".join(f"{c['phases'].get(phase, 0.0):18.1f}" for c in columns.values()))
    lines.append(f"{'total':12s}" + "".join(f"{c['wall']:18.1f}" for c in columns.values()))
    if "before" in columns:
        before = columns["before"]["wall"]
        lines.append(f"{'x faster':12s}" + "".join(f"{before / c['wall']:18.2f}" for c in columns.values()))
    for name, c in columns.items():
        share = (c["phases"]["evaluation"] + c["phases"]["env builds"]) / c["wall"]
        lines.append(f"{name}: evaluation + env builds = {share:.0%} of the run")
    reference = metrics(next(iter(columns.values()))["results"])
    eager = [c for name, measured in runs.items() if not name.startswith("compiled") for c in measured]
    same = all(metrics(c["results"]) == reference for c in eager)
    lines.append(f"same results.json metrics in every eager column (final and per-round evaluations, references, "
                 f"data): {'yes' if same else 'NO'}")
    lines.append(f"nproc: {os.cpu_count()}, load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("\n".join(lines))
    if args.doc:
        command = "python benchmarks/bench_run.py" + ("" if args.baseline is None else f" --baseline {args.baseline}")
        command += "" if args.repeats == 1 else f" --repeats {args.repeats}"
        write_doc_section(args.doc, "default-run", "\n".join(
            ["## One default DAgger run, by phase", "", "```", f"$ {command}", *lines, "```"]))
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
