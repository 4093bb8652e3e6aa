"""What a command costs before it does anything: importing the package, ``--help``, composing a config.

Each command runs in a fresh interpreter, ``--repeats`` times in turn with the same
commands of ``--baseline COMMIT`` (a temporary ``git worktree``), and the median wall
time of each is printed beside the baseline's. Also printed: whether the command
loaded torch, TorchRL or dm-control, which only a job needs.

Usage:
    python benchmarks/bench_startup.py --baseline 6bb8ef7
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from checkout import checkout
from torchrl_il.io import write_doc_section

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "import torchrl_il": ["-c", "import torchrl_il"],
    "train.py --help": ["scripts/train.py", "--help"],
    "train.py --cfg job algo=dagger": ["scripts/train.py", "--cfg", "job", "algo=dagger"],
    "collect_demos.py --help": ["scripts/collect_demos.py", "--help"],
}
# Run after the command, in its interpreter: which of the heavy packages it loaded.
PROBE = ("import atexit, sys\n"
         "atexit.register(lambda: print('loaded:', ','.join(sorted({m.split('.')[0] for m in sys.modules}"
         " & {'torch', 'torchrl', 'dm_control'})) or 'none', file=sys.stderr))\n")


def timed(src: Path, args: list[str]) -> tuple[float, str]:
    """Wall seconds of ``python args`` run from ``src``, and what it loaded."""
    env = dict(os.environ, PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1")
    code = args[1] if args[0] == "-c" else f"import runpy, sys; sys.argv = {args!r}; runpy.run_path({args[0]!r}, run_name='__main__')"
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", PROBE + code], cwd=src, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"error: {' '.join(args)} failed in {src}: {done.stderr.strip().splitlines()[-1]}")
    loaded = next(line.split(": ", 1)[1] for line in done.stderr.splitlines() if line.startswith("loaded: "))
    return wall, loaded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="a commit of this repository to compare against")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--doc", default=None, help="also write the output as a section of this page")
    args = parser.parse_args()
    walls: dict[tuple[str, str], list[float]] = {}
    loaded: dict[tuple[str, str], str] = {}
    with tempfile.TemporaryDirectory() as tmp, checkout(args.baseline, Path(tmp) / "baseline") as baseline:
        for _ in range(args.repeats):  # in turn, so that a slow spell of the machine hits both
            for name, command in COMMANDS.items():
                for column, src in (("before", baseline), ("now", ROOT)):
                    wall, loaded[name, column] = timed(src, command)
                    walls.setdefault((name, column), []).append(wall)
    lines = [f"before: commit {args.baseline}; median of {args.repeats} runs of each, in turn, fresh interpreters",
             f"{'command':<34}{'before':>9}{'now':>9}{'speed-up':>10}   loads (before -> now)"]
    for name in COMMANDS:
        before, now = (statistics.median(walls[name, c]) for c in ("before", "now"))
        lines.append(f"{name:<34}{before:8.2f}s{now:8.2f}s{before / now:9.1f}x   "
                     f"{loaded[name, 'before']} -> {loaded[name, 'now']}")
    print("\n".join(lines))
    if args.doc:
        command = f"python benchmarks/bench_startup.py --baseline {args.baseline} --repeats {args.repeats}"
        write_doc_section(args.doc, "start-up", "\n".join(
            ["## Start-up: what a command costs before it runs anything", "", "```", f"$ {command}", *lines, "```"]))


if __name__ == "__main__":
    main()
