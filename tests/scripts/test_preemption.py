"""Preemption-safe runs: a run sent SIGTERM mid-training saves its state, stops, and resumes when started again."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_il.loggers import read_wandb_run, read_wandb_run_info
from torchrl_il.run_dir import WANDB_RUN_FILE
from torchrl_il.sweeps import STATUS_FILE

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
# Small enough to finish in seconds, long enough that a signal lands in the middle of training.
BC = ["env=cartpole_balance", "train.steps=1500", "train.batch_size=64", "policy.num_cells=[32,32]",
      "data.num_demos=1", "data.val_episodes=1", "eval.episodes=2", "eval.sample=false", "train.progress=false",
      "eval.background=never", "logger=wandb"]
MARKER = "training bc for 1500 gradient steps"


def _train(run_dir: Path, *args) -> subprocess.Popen:
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), *BC, *args, f"hydra.run.dir={run_dir}"]
    return subprocess.Popen(cmd, env=ENV, cwd=run_dir.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _signal_when(proc: subprocess.Popen, log: Path, marker: str, signum: int, timeout: float = 600) -> None:
    """Sends ``signum`` once ``marker`` is in the run's log (Hydra's ``train.log``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if log.is_file() and marker in log.read_text():
            proc.send_signal(signum)
            return
        time.sleep(0.02)
    raise AssertionError(f"no {marker!r} before the run ended:\n" + proc.stderr.read()[-3000:])


def _wandb_runs(run_dir: Path) -> list[Path]:
    return sorted(run_dir.glob("wandb/offline-run-*/run-*.wandb"))


@pytest.mark.slow
def test_a_bc_run_sent_sigterm_saves_a_checkpoint_and_resumes_the_same_wandb_run(tmp_path):
    run_dir = tmp_path / "run"
    first = _train(run_dir)
    _signal_when(first, run_dir / "train.log", MARKER, signal.SIGTERM)
    out, err = first.communicate(timeout=120)
    # Exit status 128 + SIGTERM, after one line saying where it stopped; no traceback, no warning, no results.
    assert first.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "Traceback" not in err and "Warning" not in err
    (line,) = [x for x in err.splitlines() if "stopped by SIGTERM" in x]
    assert line.startswith("stopped by SIGTERM at gradient step") and str(run_dir) in line
    assert not (run_dir / "results.json").exists()
    status = json.loads((run_dir / STATUS_FILE).read_text())
    assert status["status"] == "stopped" and status["signal"] == signal.SIGTERM
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    stopped_at = int(state["step"])
    assert 1 <= stopped_at < 1500 and f"gradient step {stopped_at} of 1500" in line
    assert "rng_state" in state and "optimizer" in state
    run_id = json.loads((run_dir / WANDB_RUN_FILE).read_text())["id"]
    (first_wandb,) = _wandb_runs(run_dir)
    assert read_wandb_run_info(first_wandb).run_id == run_id

    again = _train(run_dir)
    out, err = again.communicate(timeout=240)
    assert again.returncode == 0, err[-3000:]
    assert f"resuming bc at gradient step {stopped_at} of 1500" in (run_dir / "train.log").read_text()
    assert MARKER not in (run_dir / "train.log").read_text().split("resuming bc")[-1]
    assert torch.load(run_dir / "checkpoint.pt", weights_only=True)["step"] == 1500
    results = json.loads((run_dir / "results.json").read_text())
    status = json.loads((run_dir / STATUS_FILE).read_text())
    assert status["status"] == "finished" and status["resumed"] is True
    # The same wandb run, continued in a second offline folder from the step it stopped at.
    runs = _wandb_runs(run_dir)
    assert len(runs) == 2 and {read_wandb_run_info(r).run_id for r in runs} == {run_id}
    resumed_steps = [row["train/step"] for row in read_wandb_run(runs[1]) if "train/loss_bc" in row]
    assert resumed_steps and min(resumed_steps) > stopped_at and max(resumed_steps) == 1500

    # Resumed with its weights, optimizer and minibatch generator, it ends where an unstopped run ends.
    whole_dir = tmp_path / "whole"
    whole = _train(whole_dir)
    out, err = whole.communicate(timeout=240)
    assert whole.returncode == 0, err[-3000:]
    whole_results = json.loads((whole_dir / "results.json").read_text())
    assert results["eval"] == whole_results["eval"]
    assert results["config_hash"] == whole_results["config_hash"]
