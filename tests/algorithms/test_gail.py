"""GAIL with a SAC learner: the discriminator, the reward's sign, and a tiny run that resumes."""

import json

import pytest
import torch
from hydra import compose, initialize
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.algorithms.gail import GAILTrainer
from torchrl_il.trainers import SACSettings
from torchrl_il.config import register_configs
from torchrl_il.experiment import run
from torchrl_il.loggers import MetricLogger

register_configs()
SETTINGS = SACSettings(total_steps=64, init_random_steps=64, num_envs=2, frames_per_batch=32, batch_size=128,
                       num_cells=[32, 32], eval_every=0, checkpoint_every=0, progress=False,
                       compile=False)


def _toy_trainer(tmp_path, grad_penalty=1.0):
    """Expert transitions act a = tanh(2 * obs[0]) on pendulum-sized inputs; the buffer holds random ones."""
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(2000, 3, generator=gen)
    demos = TensorDict({keys.OBSERVATION: obs, keys.EXPERT_ACTION: torch.tanh(2 * obs[:, :1])}, [2000])
    trainer = GAILTrainer("pendulum_swingup", SETTINGS, tmp_path, MetricLogger(None), demonstrations=demos,
                          disc_num_cells=(64, 64), disc_lr=1e-3, grad_penalty=grad_penalty)
    random_obs = torch.randn(2000, 3, generator=gen)
    random_act = torch.rand(2000, 1, generator=gen) * 2 - 1
    trainer.buffer.extend(TensorDict({keys.OBSERVATION: random_obs, keys.ACTION: random_act}, [2000]))
    return trainer


# The penalty holds the logits' slope near 1, so on this toy (the expert's actions a curve, the
# learner's uniform around it) the logits cannot rise as steeply off the curve: a lower accuracy.
@pytest.mark.parametrize(("grad_penalty", "accuracy"), [(0.0, 0.8), (1.0, 0.7)])
def test_discriminator_separates_expert_from_random_transitions(tmp_path, grad_penalty, accuracy):
    trainer = _toy_trainer(tmp_path, grad_penalty)
    for _ in range(300):
        stats = trainer.discriminator_step()
    assert stats["accuracy"] > accuracy, stats
    assert (stats["grad_penalty"] > 0) == (grad_penalty > 0)
    # Held-out transitions, and the reward's sign: expert-like transitions earn more.
    gen = torch.Generator().manual_seed(1)
    obs = torch.randn(500, 3, generator=gen)
    expert_r = trainer.reward(obs, torch.tanh(2 * obs[:, :1]))
    random_r = trainer.reward(obs, torch.rand(500, 1, generator=gen) * 2 - 1)
    assert expert_r.shape == (500, 1)
    assert expert_r.mean() > 0 > random_r.mean()
    assert (expert_r > 0).float().mean() > 0.8 and (random_r < 0).float().mean() > 0.7


def test_sac_learns_from_the_discriminator_reward_not_the_env_reward(tmp_path):
    trainer = _toy_trainer(tmp_path)
    batch = trainer.buffer.sample()[:16]
    batch.set((keys.NEXT, keys.REWARD), torch.full((16, 1), 123.0))
    relabelled = trainer.relabel(batch)
    torch.testing.assert_close(relabelled[keys.NEXT, keys.REWARD],
                               trainer.reward(batch[keys.OBSERVATION], batch[keys.ACTION]))
    assert relabelled[keys.NEXT, keys.REWARD].abs().max() <= trainer.reward_clip


SMALL = ["env=pendulum_swingup", "algo=gail", "algo.env_steps=256", "algo.init_random_steps=64",
         "algo.frames_per_batch=32", "algo.eval_every=128", "algo.checkpoint_every=128", "env.num_envs=2",
         "data.num_demos=1", "data.val_episodes=1", "eval.episodes=2", "eval.sample=false", "logger=none",
         "train.progress=false", "train.batch_size=32", "policy.num_cells=[32,32]",
         "algo.critic_num_cells=[32,32]", "algo.disc_num_cells=[32,32]", "algo.buffer_size=1000",
         "algo.compile=false"]


def _cfg(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=[*SMALL, *overrides])


def test_tiny_run_trains_saves_and_resumes(tmp_path):
    res = run(_cfg("algo.bc_steps=20"), tmp_path)
    assert res["data"] == {"demo_episodes": 1, "expert_labels": 1000, "env_steps": 256}
    assert [e["env_steps"] for e in res["evaluations"]] == [128, 256]
    assert all(0 <= e["disc_accuracy"] <= 1 and e["expert_labels"] == 1000 for e in res["evaluations"])
    assert "normalized_return" in res["evaluations"][0]
    state = torch.load(tmp_path / "gail" / "checkpoint.pt", weights_only=True)
    meta = json.loads((tmp_path / "gail" / "checkpoint.json").read_text())
    assert state["steps"] == 256 and meta["extra"]["disc_updates"] > 0
    # The same run directory with a longer budget continues from the checkpoint.
    longer = run(_cfg("algo.bc_steps=20", "algo.env_steps=384"), tmp_path)
    assert longer["data"]["env_steps"] == 384
    assert [e["env_steps"] for e in longer["evaluations"]] == [128, 256, 384]
    assert longer["evaluations"][:2] == res["evaluations"]
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["algo"] == "gail" and saved["data"]["env_steps"] == 384


def test_gail_needs_a_reparameterizable_actor(tmp_path):
    with pytest.raises(ValueError, match="algo=gail trains its actor with SAC.*policy=gaussian.*got policy=mog"):
        run(_cfg("policy=mog"), tmp_path)


def test_gail_needs_the_plain_observation(tmp_path):
    with pytest.raises(ValueError, match="algo=gail needs the learner to see the plain observation"):
        run(_cfg("env=reacher_easy", "backbone.angles=sincos"), tmp_path)
    assert not (tmp_path / "results.json").exists()
