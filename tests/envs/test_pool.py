"""EnvPool: a run's batched environments are built once and handed out re-seeded."""

import torch
from hydra import compose, initialize

from torchrl_il.config import register_configs
from torchrl_il.envs import BatchedDMControlEnv, EnvPool, make_env
from torchrl_il.experiment import run


def _rollout(env):
    return env.rollout(30, break_when_any_done=False, auto_reset=True,
                       policy=lambda td: td.set("action", torch.full((2, 1), 0.3)))


def test_the_pool_hands_out_what_make_env_builds():
    with EnvPool() as pool:
        first = _rollout(pool.get("cartpole_swingup", seed=3, num_envs=2, max_episode_steps=20))
        again = pool.get("cartpole_swingup", seed=9, num_envs=2, max_episode_steps=20)
        assert torch.equal(_rollout(again)["next", "observation"],
                           _rollout(make_env("cartpole_swingup", seed=9, num_envs=2, max_episode_steps=20))[
                               "next", "observation"])
        assert pool.builds == 1
        pool.get("cartpole_swingup", seed=0, num_envs=3)
        assert pool.builds == 2
    assert first.shape == (2, 30)


def test_an_interactive_run_builds_each_batch_once(tmp_path, monkeypatch):
    builds = []
    original = BatchedDMControlEnv._build

    def counted(self, seed):
        builds.append(self.num_envs)
        return original(self, seed)

    monkeypatch.setattr(BatchedDMControlEnv, "_build", counted)
    register_configs()
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[
            "env=point_mass_easy", "algo=dagger", "algo.rounds=3", "algo.labels_per_round=100",
            "algo.episode_steps=50", "algo.steps_per_round=10", "eval.episodes=3", "logger=none",
            "train.progress=false", "policy.num_cells=[16]", "env.num_envs=2"])
    run(cfg, tmp_path / "run")
    # One evaluation batch (3 envs: the references, 3 rounds, the sampled final) and one
    # collection batch (2 envs, every round), where each used to be built for every use.
    assert sorted(builds) == [2, 3]
