"""Run folders: output paths checked before any work, one writer at a time, one identity per folder."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize

from torchrl_il.config import register_configs
from torchrl_il.experiment import run
from torchrl_il.runs import (
    IDENTITY_FILE,
    LOCK_FILE,
    OutputPathError,
    RunFolder,
    RunFolderBusy,
    RunIdentityError,
    check_identity,
    check_output_dir,
    identity_differences,
    run_identity,
)

register_configs()
ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}


def _cfg(*overrides):
    with initialize(version_base=None, config_path="../conf"):
        return compose("config", overrides=["logger=none", "train.progress=false", *overrides])


def _script(name: str, *args, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / name), *args], env=ENV, cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _one_error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr[-2000:]
    assert "Traceback" not in stderr
    return lines[0]


# -- output paths ----------------------------------------------------------------------


def test_a_creatable_folder_passes_and_is_not_created(tmp_path):
    target = tmp_path / "a" / "b"
    assert check_output_dir(target, files=("results.json",)) == target
    assert not (tmp_path / "a").exists()


def test_a_regular_file_in_the_path_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputPathError, match=r"^out=.*file/x/y cannot be created: .*file is a regular file"):
        check_output_dir(tmp_path / "file" / "x" / "y", label="out=")
    with pytest.raises(OutputPathError, match=r"^run folder .*file cannot be created"):
        check_output_dir(tmp_path / "file")


def test_an_output_file_that_is_a_folder_is_refused(tmp_path):
    (tmp_path / "results.json").mkdir()
    with pytest.raises(OutputPathError, match=r"results.json is a folder; the run writes its results.json there"):
        check_output_dir(tmp_path, files=("checkpoint.pt", "results.json"))


def test_an_unwritable_folder_is_refused(tmp_path, monkeypatch):
    # Permission bits do not bind root, who may run the tests: the check asks os.access.
    monkeypatch.setattr(os, "access", lambda path, mode: Path(path) != tmp_path)
    with pytest.raises(OutputPathError, match=r"cannot be written: .* is not writable, so the folder cannot be"):
        check_output_dir(tmp_path / "run")
    with pytest.raises(OutputPathError, match=r"run folder .* cannot be written: .* is not writable$"):
        check_output_dir(tmp_path)


def test_run_refuses_results_json_as_a_folder_before_any_work(tmp_path):
    (tmp_path / "results.json").mkdir()
    start = time.perf_counter()
    with pytest.raises(OutputPathError, match="results.json is a folder"):
        run(_cfg("env=cartpole_balance"), tmp_path)
    assert time.perf_counter() - start < 5  # refused before the demonstrations or any training
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


@pytest.mark.slow
def test_hydra_run_dir_below_a_regular_file_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    res = _script("train.py", f"hydra.run.dir={tmp_path / 'file' / 'sub'}", "logger=none", cwd=tmp_path)
    assert res.returncode == 2
    line = _one_error_line(res.stderr)
    assert line == f"error: hydra.run.dir={tmp_path / 'file' / 'sub'} cannot be created: {tmp_path / 'file'} " \
                   "is a regular file, not a folder"
    assert (tmp_path / "file").read_text() == "x"


@pytest.mark.slow
def test_a_multirun_sweep_dir_below_a_regular_file_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    res = _script("train.py", "-m", f"hydra.sweep.dir={tmp_path / 'file' / 'sweep'}", "seed=0,1", "logger=none",
                  cwd=tmp_path)
    assert res.returncode == 2
    assert "hydra.sweep.dir=" in _one_error_line(res.stderr)


@pytest.mark.slow
def test_collect_out_below_a_regular_file_is_refused_before_collecting(tmp_path):
    (tmp_path / "file").write_text("x")
    # A million episodes: collecting them first would run far past the timeout.
    res = _script("collect_demos.py", "env=cartpole_balance", "episodes=1000000",
                  f"out={tmp_path / 'file' / 'demos'}", f"hydra.run.dir={tmp_path / 'hydra'}", cwd=tmp_path)
    assert res.returncode == 2
    assert _one_error_line(res.stderr) == (
        f"error: out={tmp_path / 'file' / 'demos'} cannot be created: {tmp_path / 'file'} is a regular file, not a folder")


# -- one writer per folder ---------------------------------------------------------------


def test_a_second_writer_is_refused_until_the_first_releases(tmp_path):
    with RunFolder(tmp_path / "run") as first:
        assert first.held and (tmp_path / "run" / LOCK_FILE).is_file()
        with pytest.raises(RunFolderBusy, match=r"^another run is writing .*run; stop it or use another run directory$"):
            RunFolder(tmp_path / "run").acquire()
    assert not first.held
    RunFolder(tmp_path / "run").acquire().release()


def _holds_lock(pid: int, lock: Path) -> bool:
    """Whether process ``pid`` holds a ``flock`` on ``lock`` (read from ``/proc/locks``, taking none)."""
    if not lock.exists():
        return False
    inode = lock.stat().st_ino
    for line in Path("/proc/locks").read_text().splitlines():
        fields = line.split()
        if "FLOCK" in fields and str(pid) in fields and any(f.endswith(f":{inode}") for f in fields):
            return True
    return False


def _second_run_is_refused(tmp_path: Path, *args: str) -> None:
    run_dir = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "env=cartpole_balance", "logger=none",
           "train.progress=false", "eval.episodes=1", "data.num_demos=2", "data.val_episodes=1",
           "policy.num_cells=[32,32]", f"hydra.run.dir={run_dir}", *args]
    first = subprocess.Popen(cmd, env=ENV, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not _holds_lock(first.pid, run_dir / LOCK_FILE):
            assert first.poll() is None, first.stderr.read()[-2000:]
            assert time.monotonic() < deadline, "the first run never took the lock"
            time.sleep(0.05)
        second = subprocess.run(cmd, env=ENV, cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert first.poll() is None, "the first run ended before the second tried the folder"
    finally:
        first.kill()
        first.wait()
    assert second.returncode == 2
    assert _one_error_line(second.stderr) == (
        f"error: another run is writing {run_dir}; stop it or use another run directory")
    assert not (run_dir / "results.json").exists()


@pytest.mark.slow
def test_a_second_bc_run_in_the_same_folder_is_refused(tmp_path):
    _second_run_is_refused(tmp_path, "algo=bc", "train.steps=1000000")


@pytest.mark.slow
def test_a_second_dagger_run_in_the_same_folder_is_refused(tmp_path):
    _second_run_is_refused(tmp_path, "algo=dagger", "algo.rounds=1000", "algo.labels_per_round=100",
                           "algo.episode_steps=50", "algo.steps_per_round=100")


# -- run identity -----------------------------------------------------------------------


def test_identity_leaves_out_what_may_change_on_resume():
    identity = run_identity(_cfg("algo=dagger", "algo.rounds=7", "algo.workers=2", "train.threads=3"))
    assert list(identity) == ["task", "expert", "algo", "policy", "backbone", "seed", "data", "train"]
    assert identity["task"] == "cartpole_swingup" and identity["algo"]["name"] == "dagger"
    assert "rounds" not in identity["algo"] and "workers" not in identity["algo"]
    assert "threads" not in identity["train"] and "progress" not in identity["train"]
    assert identity["algo"]["labels_per_round"] > 0  # the per-round budget is part of it
    assert identity == run_identity(_cfg("algo=dagger", "algo.rounds=2", "train.threads=1", "logger=wandb"))
    assert identity != run_identity(_cfg("algo=dagger", "algo.steps_per_round=7"))


def test_identity_differences_name_each_key_with_both_values():
    saved = {"task": "cartpole_balance", "algo": {"beta": 0.5, "name": "dagger"}, "seed": 0}
    now = {"task": "cartpole_swingup", "algo": {"beta": 0.3, "name": "dagger"}, "seed": 3, "extra": 1}
    assert identity_differences(saved, now) == [
        "task ('cartpole_balance' saved, 'cartpole_swingup' now)",
        "algo.beta (0.5 saved, 0.3 now)",
        "seed (0 saved, 3 now)",
        "extra (unset saved, 1 now)",
    ]


def test_a_key_added_since_at_its_neutral_value_is_no_difference():
    saved = {"task": "cartpole_swingup", "policy": {"name": "gaussian"}, "data": {"num_demos": 10}}
    now = {"task": "cartpole_swingup", "policy": {"name": "gaussian", "chunk": 1, "execute": None},
           "data": {"num_demos": 10, "format": "auto"}}
    assert identity_differences(saved, now) == []
    assert identity_differences(saved, {**now, "policy": {"name": "gaussian", "chunk": 4}}) == [
        "policy.chunk (unset saved, 4 now)"]


def test_check_identity_writes_then_refuses_another(tmp_path):
    identity = {"task": "cartpole_balance", "seed": 0, "train": {"lr": 1e-3}}
    check_identity(tmp_path, identity, resuming=False)
    assert json.loads((tmp_path / IDENTITY_FILE).read_text()) == identity
    check_identity(tmp_path, identity, resuming=True)  # the same run resumes
    with pytest.raises(RunIdentityError) as err:
        check_identity(tmp_path, {**identity, "seed": 3}, resuming=True)
    assert str(err.value) == f"run folder {tmp_path} holds the saved rounds of another run: seed (0 saved, 3 now)"
    # Without saved progress there is nothing to protect: the new identity replaces the old.
    check_identity(tmp_path, {**identity, "seed": 3}, resuming=False)
    assert json.loads((tmp_path / IDENTITY_FILE).read_text())["seed"] == 3


GAIL = ["env=pendulum_swingup", "algo=gail", "algo.env_steps=64", "algo.init_random_steps=32",
        "algo.frames_per_batch=32", "algo.eval_every=64", "algo.checkpoint_every=64", "env.num_envs=2",
        "data.num_demos=1", "data.val_episodes=1", "eval.episodes=1", "eval.sample=false",
        "train.batch_size=16", "policy.num_cells=[16,16]", "algo.critic_num_cells=[16,16]",
        "algo.disc_num_cells=[16,16]", "algo.buffer_size=200", "algo.compile=false"]


@pytest.mark.slow
def test_a_gail_run_resumes_only_under_its_own_identity(tmp_path):
    run(_cfg(*GAIL), tmp_path)
    (tmp_path / "results.json").unlink()  # as if killed after its last checkpoint
    saved = json.loads((tmp_path / IDENTITY_FILE).read_text())
    assert saved["task"] == "pendulum_swingup" and saved["algo"]["name"] == "gail"
    assert "env_steps" not in saved["algo"]
    checkpoint = (tmp_path / "gail" / "checkpoint.pt").read_bytes()
    with pytest.raises(RunIdentityError, match=(
            r"holds the checkpoint of another run: algo.disc_lr \(0.0003 saved, 0.001 now\); seed \(0 saved, 2 now\)")):
        run(_cfg(*GAIL, "seed=2", "algo.disc_lr=1e-3", "algo.env_steps=128"), tmp_path)
    with pytest.raises(ValueError, match=r"already holds a checkpoint at 64 environment steps and "
                                         r"algo.env_steps=32 asks for fewer"):
        run(_cfg(*GAIL, "algo.env_steps=32"), tmp_path)
    assert (tmp_path / "gail" / "checkpoint.pt").read_bytes() == checkpoint
