"""The scripts as a user runs them: subprocesses with tiny budgets."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
TINY = ["train.steps=50", "data.num_demos=1", "data.val_episodes=1", "eval.episodes=2", "train.progress=false"]
RESULT_KEYS = {
    "task": str, "algo": str, "policy": str, "seed": int,
}


def _run(script, *args, cwd, timeout=240):
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
    )


def _check_results(path: Path, task: str):
    res = json.loads(path.read_text())
    for key, typ in RESULT_KEYS.items():
        assert isinstance(res[key], typ)
    assert res["task"] == task and res["algo"] == "bc" and res["policy"] == "gaussian"
    assert set(res["expert"]) >= {"return_mean", "return_std", "episodes"}
    assert set(res["random"]) >= {"return_mean"}
    ev = res["eval"]
    assert set(ev) >= {"return_mean", "return_std", "episodes", "normalized_return",
                       "success_rate", "disagreement_rate"}
    assert ev["episodes"] == 2 and res["expert"]["episodes"] == 2
    assert 0.0 <= ev["disagreement_rate"] <= 1.0
    expected = (ev["return_mean"] - res["random"]["return_mean"]) / (
        res["expert"]["return_mean"] - res["random"]["return_mean"])
    assert ev["normalized_return"] == pytest.approx(expected)
    assert res["data"] == {"demo_episodes": 1, "expert_labels": 1000}
    assert set(res["time"]) >= {"total_s", "train_s", "collect_s"}
    assert res["time"]["total_s"] >= res["time"]["train_s"] > 0
    return res


def test_train_end_to_end_with_wandb(tmp_path):
    out = tmp_path / "run"
    proc = _run("train.py", "env=reacher_easy", "seed=3", *TINY, f"hydra.run.dir={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = _check_results(out / "results.json", "reacher_easy")
    assert res["seed"] == 3 and res["eval"]["success_rate"] is not None
    assert (out / "checkpoint.pt").is_file()
    import torch

    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["step"] == 50 and "policy" in state and "optimizer" in state
    from torchrl_il.loggers import read_wandb_run, read_wandb_run_info

    rows = read_wandb_run(out)
    logged = {k for row in rows for k in row}
    assert {"eval/normalized_return", "train/loss_bc", "data/expert_labels"} <= logged
    final = [r for r in rows if "eval/return_mean" in r][-1]
    assert final["eval/return_mean"] == pytest.approx(res["eval"]["return_mean"])
    info = read_wandb_run_info(out)
    assert set(info.tags) >= {"reacher_easy", "bc", "gaussian"}
    assert info.config["env"]["name"] == "reacher_easy"


def test_multirun_and_aggregate(tmp_path):
    sweep = tmp_path / "sweep"
    proc = _run("train.py", "-m", "env=cartpole_balance", "seed=0,1", "logger=csv", *TINY,
                f"hydra.sweep.dir={sweep}", cwd=tmp_path, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    files = sorted(sweep.rglob("results.json"))
    assert len(files) == 2
    seeds = sorted(json.loads(f.read_text())["seed"] for f in files)
    assert seeds == [0, 1]
    agg = subprocess.run([sys.executable, str(ROOT / "scripts" / "aggregate.py"), str(sweep)],
                         capture_output=True, text=True, timeout=120)
    assert agg.returncode == 0, agg.stderr
    table = (sweep / "summary.md").read_text()
    assert "| cartpole_balance | bc | gaussian |" in table and "±" in table
    assert (sweep / "summary.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "args, message",
    [
        (["env=nope"], "Available options in 'env'"),
        (["policy=nope"], "Available options in 'policy'"),
        (["algo=nope"], "Available options in 'algo'"),
        (["data.num_demos=-2"], "error: data.num_demos must be at least 1, got -2"),
        (["train.steps=-1"], "error: train.steps must be at least 0, got -1"),
    ],
)
def test_bad_input_fails_cleanly(tmp_path, args, message):
    out = tmp_path / "run"
    proc = _run("train.py", *args, "logger=none", f"hydra.run.dir={out}", cwd=tmp_path)
    assert proc.returncode != 0
    assert message in proc.stderr
    if message.startswith("error:"):
        assert proc.stderr.strip().splitlines()[-1] == message
    assert not (out / "results.json").exists()
    assert not (out / "checkpoint.pt").exists()


def test_dataset_from_another_task_is_refused(tmp_path):
    data = tmp_path / "ds"
    proc = _run("collect_demos.py", "env=point_mass_easy", "episodes=2", f"out={data}",
                f"hydra.run.dir={tmp_path / 'c'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (data / "metadata.json").is_file()
    again = _run("collect_demos.py", "env=point_mass_easy", "episodes=2", f"out={data}",
                 f"hydra.run.dir={tmp_path / 'c2'}", cwd=tmp_path)
    assert again.returncode != 0 and "already exists" in again.stderr
    out = tmp_path / "run"
    proc = _run("train.py", "env=reacher_easy", f"data.path={data}", *TINY, "logger=none",
                f"hydra.run.dir={out}", cwd=tmp_path)
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines()[-1] == (
        f"error: dataset {data} was collected on task 'point_mass_easy', not 'reacher_easy'")
    assert not (out / "results.json").exists()
    # The same dataset trains its own task.
    proc = _run("train.py", "env=point_mass_easy", f"data.path={data}", *TINY, "logger=none",
                f"hydra.run.dir={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((out / "results.json").read_text())["data"]["expert_labels"] == 1000
