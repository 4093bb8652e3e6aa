"""Sweeps that resume: a real multirun killed with SIGKILL, started again in the same folder."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_il.sweeps import (
    STATUS_FILE,
    SweepConfigError,
    config_hash,
    differing_keys,
    mark_failed,
    read_sweep,
    skip_if_finished,
    summarize_sweep,
)

ROOT = Path(__file__).resolve().parents[2]
TINY = ["logger=none", "train.steps=50", "data.num_demos=1", "data.val_episodes=1", "eval.episodes=1",
        "eval.sample=false", "train.progress=false", "hydra/launcher=basic"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}


def _sweep(sweep: Path, *args) -> subprocess.Popen:
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "-m", *TINY, *args, f"hydra.sweep.dir={sweep}"]
    return subprocess.Popen(cmd, env=ENV, cwd=sweep.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _kill_when(proc: subprocess.Popen, ready, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None and not ready():
        time.sleep(0.02)
    assert proc.poll() is None, "the sweep ended before it could be killed:\n" + proc.stderr.read()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def _snapshot(folder: Path, names) -> dict:
    return {n: ((folder / n).read_bytes(), (folder / n).stat().st_mtime_ns) for n in names}


def _summary_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.startswith("sweep ")]
    assert len(lines) == 1, stderr[-3000:]
    return lines[0]


@pytest.mark.slow
def test_killed_bc_sweep_resumes_only_the_killed_and_unstarted_jobs(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["env=cartpole_balance", "seed=0,1,2,3"]
    first = _sweep(sweep, *args)
    _kill_when(first, lambda: (sweep / "2" / STATUS_FILE).is_file())
    assert sorted(p.parent.name for p in sweep.rglob("results.json")) == ["0", "1"]
    assert json.loads((sweep / "2" / STATUS_FILE).read_text())["status"] == "running"
    kept = {job: _snapshot(sweep / job, ("results.json", "checkpoint.pt")) for job in ("0", "1")}

    # The partial sweep reads: two finished runs, the killed job and the unstarted one named.
    partial = read_sweep(sweep)
    assert [r["seed"] for r in partial.results] == [0, 1]
    assert [(j.path.name, j.status) for j in partial.missing] == [("2", "running"), ("3", None)]
    assert "seed=3" in partial.missing_line() and "not started" in partial.missing_line()
    agg = subprocess.run([sys.executable, str(ROOT / "scripts" / "aggregate.py"), str(sweep),
                          "--out", str(tmp_path / "agg")], capture_output=True, text=True, timeout=120, env=ENV)
    assert agg.returncode == 0, agg.stderr
    assert "| cartpole_balance | bc | gaussian |" in (tmp_path / "agg" / "summary.md").read_text()
    assert "2 job(s)" in agg.stderr and "seed=2" in agg.stderr and "seed=3" in agg.stderr

    again = _sweep(sweep, *args)
    out, err = again.communicate(timeout=300)
    assert again.returncode == 0, err[-3000:]
    assert _summary_line(err) == f"sweep {sweep}: 4 jobs: 2 finished, 2 skipped, 0 resumed, 0 failed, 0 missing"
    assert out.count("skipped: ") == 2  # Hydra logs to stdout
    for job, files in kept.items():
        assert _snapshot(sweep / job, files) == files, job  # bytes and mtimes untouched
        assert json.loads((sweep / job / STATUS_FILE).read_text())["status"] == "skipped"
    results = {p.parent.name: json.loads(p.read_text()) for p in sweep.rglob("results.json")}
    assert sorted(results) == ["0", "1", "2", "3"]
    assert [results[j]["seed"] for j in "0123"] == [0, 1, 2, 3]
    assert all(r["config_hash"] == config_hash(r["config"]) for r in results.values())
    assert read_sweep(sweep).missing == []
    assert json.loads((sweep / "sweep.json").read_text())["skipped"] == 2


@pytest.mark.slow
def test_killed_dagger_sweep_resumes_after_its_first_round(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["env=point_mass_easy", "algo=dagger", "algo.rounds=2", "algo.labels_per_round=100",
            "algo.episode_steps=50", "algo.steps_per_round=300", "env.num_envs=2", "policy.num_cells=[32,32]",
            "seed=0,1"]
    state = sweep / "0" / "interactive" / "state.pt"
    first = _sweep(sweep, *args)
    _kill_when(first, lambda: state.is_file() and torch.load(state, weights_only=True)["round"] >= 1)
    assert not (sweep / "0" / "results.json").exists() and not (sweep / "1").exists()
    round0 = _snapshot(sweep / "0" / "interactive" / "policies", ("round_000.pt",))

    again = _sweep(sweep, *args)
    out, err = again.communicate(timeout=300)
    assert again.returncode == 0, err[-3000:]
    assert _summary_line(err) == f"sweep {sweep}: 2 jobs: 1 finished, 0 skipped, 1 resumed, 0 failed, 0 missing"
    assert _snapshot(sweep / "0" / "interactive" / "policies", round0) == round0
    res = json.loads((sweep / "0" / "results.json").read_text())
    assert [r["round"] for r in res["rounds"]] == [0, 1]
    assert res["data"]["expert_labels"] == 200
    status = json.loads((sweep / "0" / STATUS_FILE).read_text())
    assert status["status"] == "finished" and status["resumed"] is True


@pytest.mark.slow
def test_a_failed_job_lets_the_others_run_and_the_sweep_exits_2(tmp_path):
    """A job's bad input is its one line; the sweep runs the rest, names it, and exits 2."""
    sweep = tmp_path / "sweep"
    # seed=0 finishes (train.steps=0 is an untrained policy); data.num_demos=-1 is refused.
    proc = _sweep(sweep, "env=cartpole_balance", "train.steps=0", "data.num_demos=-1,1")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err[-3000:]
    assert "error: job 0: data.num_demos must be at least 1, got -1" in err
    assert _summary_line(err) == f"sweep {sweep}: 2 jobs: 1 finished, 0 skipped, 0 resumed, 1 failed, 0 missing"
    assert "Traceback" not in err
    assert (sweep / "1" / "results.json").is_file() and not (sweep / "0" / "results.json").exists()
    assert json.loads((sweep / "0" / STATUS_FILE).read_text())["status"] == "failed"
    summary = summarize_sweep(sweep)
    assert summary["failed"] == 1 and "data.num_demos=-1" in summary["failed_jobs"][0]


def _cfg(**train):
    return OmegaConf.create({"seed": 0, "env": {"name": "cartpole_balance"}, "algo": {"name": "bc", "rounds": 1},
                             "logger": {"kind": "wandb"}, "train": {"lr": 1e-3, "progress": True, **train}})


def test_config_hash_leaves_out_what_does_not_change_the_result():
    base = _cfg(threads=0)
    assert config_hash(base) == config_hash(_cfg(threads=2, progress=False))
    other = OmegaConf.merge(base, {"logger": {"kind": "none"}})
    assert config_hash(base) == config_hash(other)
    assert config_hash(base) != config_hash(_cfg(threads=0, lr=2e-3))
    assert differing_keys(base, OmegaConf.merge(base, {"seed": 1, "train": {"lr": 2e-3}})) == ["seed", "train.lr"]


def test_keys_added_at_their_neutral_value_leave_the_hash_of_older_runs():
    """A run recorded before the chunking options existed is the same config as one at chunk=1."""
    before = OmegaConf.merge(_cfg(), {"policy": {"name": "gaussian", "num_cells": [32]}})
    now = OmegaConf.merge(before, {"policy": {"chunk": 1, "execute": None, "temporal_ensemble": None}})
    assert config_hash(now) == config_hash(before) and differing_keys(before, now) == []
    chunked = OmegaConf.merge(now, {"policy": {"chunk": 4, "temporal_ensemble": 0.1}})
    assert config_hash(chunked) != config_hash(before)
    assert differing_keys(before, chunked) == ["policy.chunk", "policy.temporal_ensemble"]


def test_a_folder_with_another_configs_results_is_refused(tmp_path):
    cfg = _cfg()
    (tmp_path / "results.json").write_text(json.dumps({"config_hash": config_hash(cfg),
                                                        "config": OmegaConf.to_container(cfg)}))
    assert skip_if_finished(cfg, tmp_path)["config_hash"] == config_hash(cfg)
    assert json.loads((tmp_path / STATUS_FILE).read_text())["status"] == "skipped"
    with pytest.raises(SweepConfigError, match=r"holds the results of another config \(differs in seed, train.lr\)"):
        skip_if_finished(OmegaConf.merge(cfg, {"seed": 3, "train": {"lr": 0.1}}), tmp_path)
    # A larger budget continues a run that resumes, and only such a run.
    longer = OmegaConf.merge(cfg, {"algo": {"rounds": 4}})
    with pytest.raises(SweepConfigError, match="differs in algo.rounds"):
        skip_if_finished(longer, tmp_path)
    (tmp_path / "interactive").mkdir()
    (tmp_path / "interactive" / "state.pt").write_bytes(b"")
    assert skip_if_finished(longer, tmp_path) is None
    # The refused job's failure leaves the finished folder's status as it was.
    mark_failed(tmp_path, "holds the results of another config")
    assert json.loads((tmp_path / STATUS_FILE).read_text())["status"] == "skipped"
    (tmp_path / "results.json").write_text("{}")
    with pytest.raises(SweepConfigError, match="records no config_hash"):
        skip_if_finished(cfg, tmp_path)


def test_resumable_state_is_where_the_algorithms_keep_it():
    from torchrl_il.config.schemas import OFF_POLICY_ALGOS
    from torchrl_il.trainers.sac import CHECKPOINT_FILE
    from torchrl_il.data.aggregation import STATE_FILE
    from torchrl_il.sweeps import RESUMABLE_STATE

    # An off-policy run (gail, airl, sqil) keeps its checkpoint in a folder named after the algorithm.
    assert set(RESUMABLE_STATE) == {f"interactive/{STATE_FILE}", *(f"{name}/{CHECKPOINT_FILE}" for name in OFF_POLICY_ALGOS)}
