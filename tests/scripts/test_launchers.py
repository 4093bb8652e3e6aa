"""Sweeps through Hydra's launchers: submitit's local executor gives what joblib gives, and resumes a killed sweep."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.scripts.test_sweep_resume import ENV, ROOT, _snapshot, _summary_line
from torchrl_il.sweeps import STATUS_FILE

pytest.importorskip("hydra_plugins.hydra_submitit_launcher")

TINY = ["env=cartpole_balance", "logger=none", "data.num_demos=1", "data.val_episodes=1", "eval.episodes=1",
        "eval.sample=false", "train.progress=false", "train.batch_size=64", "policy.num_cells=[32,32]"]
#: what a job's results measured (timings left out)
METRICS = ("eval", "data", "expert", "random", "seed", "config_hash")


def _sweep(sweep: Path, launcher: str, *args) -> subprocess.Popen:
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "-m", f"hydra/launcher={launcher}", *TINY, *args,
           f"hydra.sweep.dir={sweep}"]
    # Its own session, so that the sweep and every job it started can be killed at once.
    return subprocess.Popen(cmd, env=ENV, cwd=sweep.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _metrics(sweep: Path) -> dict:
    return {p.parent.name: {k: json.loads(p.read_text())[k] for k in METRICS} for p in sweep.glob("*/results.json")}


@pytest.mark.slow
def test_a_submitit_local_sweep_gives_the_results_of_the_same_jobs_through_joblib(tmp_path):
    args = ["train.steps=50,100", "seed=0,1"]
    runs = {}
    for launcher in ("joblib", "submitit_local"):
        sweep = tmp_path / launcher
        proc = _sweep(sweep, launcher, *args)
        out, err = proc.communicate(timeout=400)
        assert proc.returncode == 0, err[-3000:]
        assert _summary_line(err) == f"sweep {sweep}: 4 jobs: 4 finished, 0 skipped, 0 resumed, 0 failed, 0 missing"
        # Quiet: the launcher configs' schema check warns in no process, the jobs' included.
        assert "ConfigStore schema" not in err and "Warning" not in err, err[-3000:]
        runs[launcher] = _metrics(sweep)
    assert sorted(runs["joblib"]) == ["0", "1", "2", "3"]
    assert runs["submitit_local"] == runs["joblib"]
    # Each submitit job ran in its own process, its pickles and logs in the sweep folder.
    assert len(list((tmp_path / "submitit_local" / ".submitit").glob("*/*_submitted.pkl"))) == 4


@pytest.mark.slow
def test_a_killed_submitit_local_sweep_runs_only_its_unfinished_jobs_when_started_again(tmp_path):
    """The sweep and its jobs killed by SIGKILL (a node lost) while the long jobs run; the short ones had finished.

    submitit's local executor starts every job at once, so no job is left unstarted here
    (tests/scripts/test_sweep_resume.py has unstarted jobs, in one process).
    """
    sweep = tmp_path / "sweep"
    args = ["train.steps=20,3000", "seed=0,1"]  # jobs 0 and 1 short, 2 and 3 long
    first = _sweep(sweep, "submitit_local", *args)
    deadline = time.monotonic() + 600  # four jobs at once on a busy 2-core machine
    while time.monotonic() < deadline and first.poll() is None:
        if all((sweep / j / "results.json").is_file() for j in "01"):
            break
        time.sleep(0.05)
    assert first.poll() is None, "the sweep ended before it could be killed:\n" + first.stderr.read()[-3000:]
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    assert sorted(p.parent.name for p in sweep.glob("*/results.json")) == ["0", "1"]
    assert {json.loads((sweep / j / STATUS_FILE).read_text())["status"] for j in "23"} == {"running"}
    kept = {job: _snapshot(sweep / job, ("results.json", "checkpoint.pt")) for job in "01"}

    again = _sweep(sweep, "submitit_local", *args)
    out, err = again.communicate(timeout=400)
    assert again.returncode == 0, err[-3000:]
    # The long jobs run again: from the start, or from a checkpoint one of them had written
    # before the kill (how far each got depends on the load).
    counts = re.fullmatch(rf"sweep {re.escape(str(sweep))}: 4 jobs: (\d) finished, 2 skipped, (\d) resumed, "
                          r"0 failed, 0 missing", _summary_line(err))
    assert counts and int(counts[1]) + int(counts[2]) == 2, _summary_line(err)
    for job, files in kept.items():
        assert _snapshot(sweep / job, files) == files, job  # bytes and mtimes untouched
        assert json.loads((sweep / job / STATUS_FILE).read_text())["status"] == "skipped"
    results = {p.parent.name: json.loads(p.read_text()) for p in sweep.glob("*/results.json")}
    assert sorted(results) == ["0", "1", "2", "3"]
    assert [results[j]["config"]["train"]["steps"] for j in "0123"] == [20, 20, 3000, 3000]
