"""GAIL, AIRL and SQIL killed with SIGKILL between two checkpoints resume from the first, losing and doubling nothing."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.algorithms.airl import AIRLTrainer
from torchrl_il.algorithms.gail import GAILTrainer
from torchrl_il.algorithms.off_policy import sac_settings
from torchrl_il.algorithms.sqil import SQILTrainer
from torchrl_il.trainers.sac import CHECKPOINT_FILE
from torchrl_il.config import register_configs
from torchrl_il.envs import make_env
from torchrl_il.loggers import MetricLogger
from torchrl_il.policies.backbones import policy_from_config

register_configs()
ROOT = Path(__file__).resolve().parents[2]
BUDGET, EVERY = 768, 256
TRAINERS = {"gail": GAILTrainer, "airl": AIRLTrainer, "sqil": SQILTrainer}
SMALL = ["env=pendulum_swingup", f"algo.env_steps={BUDGET}", "algo.init_random_steps=64",
         "algo.frames_per_batch=32", f"algo.eval_every={EVERY}", f"algo.checkpoint_every={EVERY}", "env.num_envs=2",
         "data.num_demos=1", "data.val_episodes=1", "eval.episodes=1", "eval.sample=false", "logger=none",
         "train.progress=false", "train.batch_size=32", "policy.num_cells=[32,32]",
         "algo.critic_num_cells=[32,32]", "algo.buffer_size=2000", "algo.compile=false"]


def _overrides(algo: str) -> list[str]:
    disc = [] if algo == "sqil" else ["algo.disc_num_cells=[32,32]"]
    return [f"algo={algo}", *SMALL, *disc]


def _train(run_dir: Path, algo: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), *_overrides(algo), f"hydra.run.dir={run_dir}"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _trainer(state_dir: Path, algo: str):
    """A trainer of the run's shape, restored from ``state_dir`` by its own ``load``."""
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=_overrides(algo))
    env = make_env(cfg.env.name)
    actor = policy_from_config(cfg, env.observation_spec[keys.OBSERVATION], env.action_spec)
    obs_dim, act_dim = env.observation_spec[keys.OBSERVATION].shape[-1], env.action_spec.shape[-1]
    env.close()
    demos = TensorDict({keys.OBSERVATION: torch.zeros(4, obs_dim), keys.EXPERT_ACTION: torch.zeros(4, act_dim),
                        keys.NEXT: {keys.OBSERVATION: torch.zeros(4, obs_dim)}}, [4])
    disc = {} if algo == "sqil" else {"disc_num_cells": tuple(cfg.algo.disc_num_cells)}
    trainer = TRAINERS[algo](cfg.env.name, sac_settings(cfg), state_dir, MetricLogger(None), demonstrations=demos,
                             actor=actor, **disc)
    trainer.load()
    return trainer


@pytest.mark.slow
@pytest.mark.parametrize("algo", list(TRAINERS))
def test_a_run_resumes_from_its_last_checkpoint_after_sigkill(tmp_path, algo):
    run_dir = tmp_path / "run"
    checkpoint = run_dir / algo / CHECKPOINT_FILE
    victim = _train(run_dir, algo)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and victim.poll() is None and not checkpoint.is_file():
        time.sleep(0.02)
    assert victim.poll() is None, "the run ended before its first checkpoint:\n" + victim.stdout.read()[-2000:]
    time.sleep(0.5)  # on the way to the second checkpoint
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    assert not (run_dir / "results.json").exists()
    saved = tmp_path / "first_checkpoint"
    shutil.copytree(run_dir / algo, saved)
    first = _trainer(saved, algo)
    assert EVERY <= first.steps < BUDGET and first.steps % EVERY == 0

    resumed = _train(run_dir, algo)
    out, _ = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, out[-3000:]
    assert f"resumed {algo} at {first.steps} environment steps" in out
    res = json.loads((run_dir / "results.json").read_text())
    assert res["data"]["env_steps"] == BUDGET
    steps = [e["env_steps"] for e in res["evaluations"]]
    assert steps == sorted(set(steps)) and steps[-1] == BUDGET
    assert steps == list(range(EVERY, BUDGET + 1, EVERY))
    # The evaluations made before the checkpoint are the checkpoint's, unchanged.
    kept = res["evaluations"][:len(first.history)]
    assert [(e["env_steps"], e["return_mean"]) for e in kept] == [(h["step"], h["return_mean"]) for h in first.history]

    final = _trainer(run_dir / algo, algo)
    assert final.steps == BUDGET and len(final.buffer) == BUDGET  # every step once: nothing lost or doubled
    n = len(first.buffer)
    assert n == first.steps
    before, after = first.buffer[:n], final.buffer[:n]
    for key in (keys.OBSERVATION, keys.ACTION, (keys.NEXT, keys.OBSERVATION), (keys.NEXT, keys.REWARD)):
        assert torch.equal(before.get(key), after.get(key)), key
    assert final.updates > first.updates
    if algo != "sqil":
        assert final.disc_updates > first.disc_updates
