"""SQIL on a SAC learner: constant rewards, balanced batches, and a tiny run that resumes."""

import json

import pytest
import torch
from hydra import compose, initialize
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.algorithms.sqil import SQILTrainer, balanced_batch
from torchrl_il.config import register_configs
from torchrl_il.experiment import run
from torchrl_il.loggers import MetricLogger
from torchrl_il.trainers import SACSettings

register_configs()
SETTINGS = SACSettings(total_steps=64, init_random_steps=64, num_envs=2, frames_per_batch=32, batch_size=32,
                       num_cells=[32, 32], eval_every=0, checkpoint_every=0, progress=False, compile=False)


def _transitions(n, offset, reward=None):
    td = TensorDict({keys.OBSERVATION: torch.arange(n * 3.0).view(n, 3) + offset,
                     keys.ACTION: torch.zeros(n, 1),
                     keys.NEXT: {keys.OBSERVATION: torch.zeros(n, 3), keys.DONE: torch.zeros(n, 1, dtype=torch.bool),
                                 keys.TERMINATED: torch.zeros(n, 1, dtype=torch.bool)}}, [n])
    if reward is not None:
        td.set((keys.NEXT, keys.REWARD), torch.full((n, 1), reward))
    return td


def test_balanced_batch_gives_the_demonstrations_reward_1_and_the_learner_0():
    demos, learner = _transitions(4, 0.0), _transitions(4, 1000.0, reward=-7.0)  # the env's reward is dropped
    batch = balanced_batch(demos, learner)
    assert batch.batch_size == (8,)
    torch.testing.assert_close(batch[keys.NEXT, keys.REWARD], torch.tensor([[1.0]] * 4 + [[0.0]] * 4))
    torch.testing.assert_close(batch[keys.OBSERVATION], torch.cat([demos[keys.OBSERVATION], learner[keys.OBSERVATION]]))


def _trainer(tmp_path):
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(200, 3, generator=gen) + 100.0  # far from the learner's: a batch row says where it came from
    demos = TensorDict({keys.OBSERVATION: obs, keys.EXPERT_ACTION: torch.tanh(obs[:, :1]),
                        keys.NEXT: {keys.OBSERVATION: obs + 0.1}}, [200])
    trainer = SQILTrainer("pendulum_swingup", SETTINGS, tmp_path, MetricLogger(None), demonstrations=demos)
    trainer.buffer.extend(_transitions(300, -1000.0, reward=5.0))
    return trainer


def test_each_update_reads_half_demonstrations_half_learner_transitions(tmp_path):
    trainer = _trainer(tmp_path)
    for _ in range(3):
        batch = trainer.sample_batch()
        assert batch.batch_size == (32,)
        from_demos = batch[keys.OBSERVATION][:, 0] > 50
        assert from_demos.sum() == 16
        torch.testing.assert_close(batch[keys.NEXT, keys.REWARD].squeeze(-1), from_demos.float())
        assert not batch[keys.NEXT, keys.TERMINATED].any()
    # The demonstrations' half is the expert's own transitions: its actions, its next states.
    demo_rows = batch[batch[keys.OBSERVATION][:, 0] > 50]
    torch.testing.assert_close(demo_rows[keys.ACTION], torch.tanh(demo_rows[keys.OBSERVATION][:, :1]))
    torch.testing.assert_close(demo_rows[keys.NEXT, keys.OBSERVATION], demo_rows[keys.OBSERVATION] + 0.1)


def test_a_sac_update_learns_from_the_sqil_batch(tmp_path):
    trainer = _trainer(tmp_path)
    losses = trainer._update()
    assert trainer.updates == 1 and torch.isfinite(losses["loss_qvalue"])


SMALL = ["env=cartpole_swingup", "algo=sqil", "algo.env_steps=256", "algo.init_random_steps=64",
         "algo.frames_per_batch=32", "algo.eval_every=128", "algo.checkpoint_every=128", "env.num_envs=2",
         "data.num_demos=1", "data.val_episodes=1", "eval.episodes=1", "eval.sample=false", "logger=none",
         "train.progress=false", "train.batch_size=32", "policy.num_cells=[32,32]",
         "algo.critic_num_cells=[32,32]", "algo.buffer_size=1000", "algo.compile=false"]


def _cfg(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=[*SMALL, *overrides])


def test_tiny_run_trains_saves_and_resumes(tmp_path):
    res = run(_cfg(), tmp_path)
    assert res["data"] == {"demo_episodes": 1, "expert_labels": 1000, "env_steps": 256}
    assert [e["env_steps"] for e in res["evaluations"]] == [128, 256]
    assert all(e["expert_labels"] == 1000 for e in res["evaluations"])
    state = torch.load(tmp_path / "sqil" / "checkpoint.pt", weights_only=True)
    meta = json.loads((tmp_path / "sqil" / "checkpoint.json").read_text())
    assert state["steps"] == 256 and meta["updates"] == 256 - 64
    longer = run(_cfg("algo.env_steps=384"), tmp_path)
    assert longer["data"]["env_steps"] == 384
    assert [e["env_steps"] for e in longer["evaluations"]] == [128, 256, 384]
    assert longer["evaluations"][:2] == res["evaluations"]
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["algo"] == "sqil" and saved["algo_settings"]["demo_fraction"] == 0.5


def test_sqil_refuses_a_fraction_outside_the_unit_interval(tmp_path):
    with pytest.raises(Exception, match=r"algo.demo_fraction must be in \(0, 1\), got 1.0"):
        run(_cfg("algo.demo_fraction=1.0"), tmp_path)
