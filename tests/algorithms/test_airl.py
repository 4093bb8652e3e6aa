"""AIRL on a SAC learner: the shaped reward's form, the discriminator's update, and a tiny run that resumes."""

import json

import pytest
import torch
from hydra import compose, initialize
from tensordict import TensorDict
from torch import nn

from torchrl_il import keys
from torchrl_il.algorithms.airl import AIRLTrainer
from torchrl_il.config import register_configs
from torchrl_il.experiment import run
from torchrl_il.loggers import MetricLogger
from torchrl_il.trainers import SACSettings

register_configs()
GAMMA = 0.9
SETTINGS = SACSettings(total_steps=64, init_random_steps=64, num_envs=2, frames_per_batch=32, batch_size=64,
                       num_cells=[32, 32], gamma=GAMMA, eval_every=0, checkpoint_every=0, progress=False,
                       compile=False)


class Linear(nn.Module):
    """A toy ``g`` or ``h``: a fixed linear function of the state."""

    def __init__(self, weights):
        super().__init__()
        self.register_buffer("weights", torch.tensor(weights))

    def forward(self, state):
        return (state * self.weights).sum(-1, keepdim=True)


def _trainer(tmp_path, reward_clip=10.0):
    """The expert's states lie around +1, the replay buffer's around -1: g(s) can tell them apart."""
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(500, 3, generator=gen) * 0.3 + 1.0
    demos = TensorDict({keys.OBSERVATION: obs, keys.EXPERT_ACTION: torch.tanh(2 * obs[:, :1] - 2),
                        keys.NEXT: {keys.OBSERVATION: obs + 0.1}}, [500])
    trainer = AIRLTrainer("pendulum_swingup", SETTINGS, tmp_path, MetricLogger(None), demonstrations=demos,
                          disc_num_cells=(32, 32), disc_lr=3e-3, reward_clip=reward_clip)
    n = 500
    learner_obs = torch.randn(n, 3, generator=gen) * 0.3 - 1.0
    trainer.buffer.extend(TensorDict({
        keys.OBSERVATION: learner_obs, keys.ACTION: torch.rand(n, 1, generator=gen) * 2 - 1,
        keys.NEXT: {keys.OBSERVATION: learner_obs - 0.1, keys.TERMINATED: torch.zeros(n, 1, dtype=torch.bool)}}, [n]))
    return trainer


def _batch(n=8, terminated=None, seed=1):
    gen = torch.Generator().manual_seed(seed)
    if terminated is None:
        terminated = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({keys.OBSERVATION: torch.randn(n, 3, generator=gen),
                       keys.ACTION: torch.rand(n, 1, generator=gen) * 1.8 - 0.9,
                       keys.NEXT: {keys.OBSERVATION: torch.randn(n, 3, generator=gen), keys.TERMINATED: terminated}},
                      [n])


def _policy_log_prob(trainer, batch):
    with torch.no_grad():
        dist = trainer.actor.get_dist(TensorDict({keys.OBSERVATION: batch[keys.OBSERVATION]}, batch.batch_size))
        return dist.log_prob(batch[keys.ACTION]).unsqueeze(-1)


def test_the_reward_is_the_shaped_f_minus_the_policy_log_prob(tmp_path):
    trainer = _trainer(tmp_path)
    # g(s) = s_0 and h(s) = 2 s_1: f = s_0 + gamma * 2 s'_1 - 2 s_1.
    trainer.discriminator.g = Linear([1.0, 0.0, 0.0])
    trainer.discriminator.h = Linear([0.0, 2.0, 0.0])
    ended = torch.tensor([[False], [True], [False], [False]])
    batch = _batch(4, ended)
    s, s_next = batch[keys.OBSERVATION], batch[keys.NEXT, keys.OBSERVATION]
    f = s[:, :1] + GAMMA * 2 * s_next[:, 1:2] * (~ended) - 2 * s[:, 1:2]  # no potential after an end
    log_pi = _policy_log_prob(trainer, batch)
    reward = trainer.reward_of(batch)
    torch.testing.assert_close(reward, f - log_pi)
    # That is log D - log(1 - D) for D = exp(f) / (exp(f) + pi(a|s)).
    d = torch.exp(f) / (torch.exp(f) + torch.exp(log_pi))
    torch.testing.assert_close(reward, torch.log(d) - torch.log1p(-d), rtol=1e-4, atol=1e-4)


def test_the_reward_is_clipped(tmp_path):
    trainer = _trainer(tmp_path, reward_clip=0.5)
    trainer.discriminator.g = Linear([100.0, 0.0, 0.0])
    trainer.discriminator.h = Linear([0.0, 0.0, 0.0])
    reward = trainer.reward_of(_batch(16))
    assert reward.abs().max() == pytest.approx(0.5) and (reward == 0.5).any() and (reward == -0.5).any()


def test_relabel_replaces_the_environment_reward(tmp_path):
    trainer = _trainer(tmp_path)
    batch = _batch(8)
    batch.set((keys.NEXT, keys.REWARD), torch.full((8, 1), 123.0))
    expected = trainer.reward_of(batch)
    torch.testing.assert_close(trainer.relabel(batch)[keys.NEXT, keys.REWARD], expected)


def test_the_discriminator_learns_the_expert_transitions(tmp_path):
    trainer = _trainer(tmp_path)
    for _ in range(60):
        stats = trainer.discriminator_step()
    assert stats["grad_penalty"] > 0 and trainer.disc_updates == 60
    assert stats["accuracy"] > 0.9, stats
    # The reward's sign on held-out transitions: the expert's earn more than the learner's.
    expert_like, learner_like = _batch(64, seed=2), _batch(64, seed=2)
    for batch, shift in ((expert_like, 1.0), (learner_like, -1.0)):
        batch[keys.OBSERVATION] = batch[keys.OBSERVATION] * 0.3 + shift
        batch[keys.NEXT, keys.OBSERVATION] = batch[keys.OBSERVATION] + 0.1 * shift
    expert_r, learner_r = trainer.reward_of(expert_like), trainer.reward_of(learner_like)
    assert expert_r.mean() > 0 > learner_r.mean()
    assert (expert_r > learner_r).float().mean() > 0.9


SMALL = ["env=cartpole_swingup", "algo=airl", "algo.env_steps=256", "algo.init_random_steps=64",
         "algo.frames_per_batch=32", "algo.eval_every=128", "algo.checkpoint_every=128", "env.num_envs=2",
         "data.num_demos=1", "data.val_episodes=1", "eval.episodes=1", "eval.sample=false", "logger=none",
         "train.progress=false", "train.batch_size=32", "policy.num_cells=[32,32]",
         "algo.critic_num_cells=[32,32]", "algo.disc_num_cells=[32,32]", "algo.buffer_size=1000",
         "algo.compile=false"]


def _cfg(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=[*SMALL, *overrides])


def test_tiny_run_trains_saves_and_resumes(tmp_path):
    res = run(_cfg(), tmp_path)
    assert res["data"] == {"demo_episodes": 1, "expert_labels": 1000, "env_steps": 256}
    assert [e["env_steps"] for e in res["evaluations"]] == [128, 256]
    assert all(0 <= e["disc_accuracy"] <= 1 and e["expert_labels"] == 1000 for e in res["evaluations"])
    state = torch.load(tmp_path / "airl" / "checkpoint.pt", weights_only=True)
    meta = json.loads((tmp_path / "airl" / "checkpoint.json").read_text())
    assert state["steps"] == 256 and meta["extra"]["disc_updates"] > 0 and meta["updates"] == 256 - 64
    longer = run(_cfg("algo.env_steps=384"), tmp_path)
    assert longer["data"]["env_steps"] == 384
    assert [e["env_steps"] for e in longer["evaluations"]] == [128, 256, 384]
    assert longer["evaluations"][:2] == res["evaluations"]
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["algo"] == "airl" and saved["data"]["env_steps"] == 384


def test_airl_needs_the_next_observations(tmp_path):
    demos = TensorDict({keys.OBSERVATION: torch.zeros(4, 3), keys.EXPERT_ACTION: torch.zeros(4, 1)}, [4])
    with pytest.raises(ValueError, match=r"algo=airl needs the demonstrations' next observations"):
        AIRLTrainer("pendulum_swingup", SETTINGS, tmp_path, MetricLogger(None), demonstrations=demos)
