"""SAC expert training: a tiny run trains, checkpoints, resumes and exports a loadable expert."""

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_il import keys
from torchrl_il.trainers import SACSettings
from torchrl_il.trainers import SoftActorCritic
from torchrl_il.config import register_train_expert_config
from torchrl_il.envs import make_env
from torchrl_il.experts import make_expert
from torchrl_il.experts.learned import LearnedExpert
from torchrl_il.algorithms.expert_training import train_expert
from torchrl_il.loggers import MetricLogger

CONF = str(Path(__file__).parents[2] / "conf")
TINY = dict(init_random_steps=64, num_envs=2, frames_per_batch=32, batch_size=32, num_cells=[32, 32],
            eval_every=100, eval_episodes=1, checkpoint_every=0, progress=False, compile=False)


def _cfg(run_dir, *overrides):
    register_train_expert_config()
    with initialize_config_dir(CONF, version_base=None):
        return compose("train_expert", overrides=[
            "env=pendulum_swingup", "logger=none", f"run_dir={run_dir}", "sac.total_steps=200",
            "sac.init_random_steps=64", "sac.num_envs=2", "sac.frames_per_batch=32", "sac.batch_size=32",
            "sac.num_cells=[32,32]", "sac.eval_every=100", "sac.eval_episodes=1", "sac.progress=false",
            "sac.checkpoint_every=0", "sac.compile=false", "final_episodes=2", "check_steps=20", "check_episodes=2", *overrides,
        ])


def test_tiny_run_trains_saves_resumes_and_exports(tmp_path):
    first = train_expert(_cfg(tmp_path), tmp_path)
    assert first["training"]["steps"] == 224  # whole batches of 32
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    meta = json.loads((tmp_path / "checkpoint.json").read_text())
    assert state["steps"] == 224 and meta["step"] == 224 and meta["updates"] == 224 - 64
    assert (tmp_path / "replay_buffer").is_dir()
    # Resume to a longer budget: the counters, buffer and networks continue.
    resumed = train_expert(_cfg(tmp_path, "sac.total_steps=320", "resume=true"), tmp_path)
    assert resumed["training"]["steps"] == 320
    assert resumed["training"]["updates"] == 320 - 64
    log = json.loads((tmp_path / "training_log.json").read_text())
    assert [h["step"] for h in log["history"]] == [128, 224, 320]
    # The export loads with weights_only and is an expert of the task.
    out = tmp_path / "expert" / "pendulum_swingup.pt"
    weights = torch.load(out, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in weights.values())
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["task"] == "pendulum_swingup" and meta["obs_dim"] == 3 and meta["num_cells"] == [32, 32]
    assert meta["evaluation"]["episodes"] == 2 and len(meta["check"]["returns"]) == 2
    env = make_env("pendulum_swingup")
    expert = make_expert("pendulum_swingup", "learned", action_spec=env.action_spec, path=str(out))
    assert isinstance(expert, LearnedExpert)
    action = expert(env.reset())[keys.EXPERT_ACTION]
    assert action.shape == (1,) and -1 <= action.item() <= 1


def test_exported_actor_is_the_deterministic_sac_actor(tmp_path):
    trainer = SoftActorCritic("reacher_easy", SACSettings(total_steps=64, **TINY), tmp_path, MetricLogger(None))
    trainer.train()
    env = make_env("reacher_easy")
    from torchrl.envs import ExplorationType, set_exploration_type

    from torchrl_il.experts.learned import save_learned_expert

    low, high = env.action_spec.space.low.tolist(), env.action_spec.space.high.tolist()
    save_learned_expert(trainer.actor_net, tmp_path / "e.pt", {
        "task": "reacher_easy", "obs_dim": 6, "action_low": low, "action_high": high, "num_cells": [32, 32]})
    expert = LearnedExpert(env.action_spec, task="reacher_easy", path=tmp_path / "e.pt", action_key=keys.ACTION)
    obs = torch.randn(5, 6)
    from tensordict import TensorDict

    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        sac = trainer.actor(TensorDict({keys.OBSERVATION: obs}, [5]))[keys.ACTION]
    ours = expert(TensorDict({keys.OBSERVATION: obs}, [5]))[keys.ACTION]
    torch.testing.assert_close(ours, sac)


def test_resume_refuses_another_task(tmp_path):
    trainer = SoftActorCritic("pendulum_swingup", SACSettings(total_steps=64, **TINY), tmp_path, MetricLogger(None))
    trainer.train()
    trainer.save()
    other = SoftActorCritic("cartpole_swingup", SACSettings(total_steps=64, **TINY), tmp_path, MetricLogger(None))
    with pytest.raises(ValueError, match="is for task 'pendulum_swingup', not 'cartpole_swingup'"):
        other.load()
    with pytest.raises(FileNotFoundError, match="no SAC checkpoint"):
        other.load(tmp_path / "missing.pt")


@pytest.mark.parametrize("field, value, match", [
    ("num_envs", 0, "sac.num_envs must be at least 1"),
    ("frames_per_batch", 33, "must be a multiple of sac.num_envs"),
    ("updates_per_frame", 0.0, "sac.updates_per_frame must be positive"),
    ("gamma", 1.5, "sac.gamma and sac.tau must be in"),
])
def test_bad_settings_are_one_line_errors(field, value, match):
    with pytest.raises(ValueError, match=match):
        SACSettings(**{**TINY, field: value})
