"""The shipped learned experts: they load, replay their recorded returns, and work everywhere."""

import json
import shutil

import pytest
import torch
from hydra import compose, initialize
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.config import register_configs
from torchrl_il.envs import get_task, make_env
from torchrl_il.evaluation import evaluate
from torchrl_il.experiment import run
from torchrl_il.experts import make_expert
from torchrl_il.experts.learned import (
    LearnedExpert,
    learned_expert_path,
    load_learned_metadata,
    shipped_experts,
)
from torchrl_il.algorithms.expert_training import short_horizon_returns
from torchrl_il.policies import POLICIES

register_configs()
LEARNED = ["cheetah_run", "walker_walk"]
MAX_BYTES = 2 * 1024 * 1024


def test_both_locomotion_experts_are_shipped_small_and_plain():
    assert set(LEARNED) <= set(shipped_experts())
    for task in LEARNED:
        path = learned_expert_path(task)
        assert path.stat().st_size <= MAX_BYTES
        weights = torch.load(path, weights_only=True)
        assert all(isinstance(v, torch.Tensor) for v in weights.values())
        meta = load_learned_metadata(path)
        assert meta["task"] == task and meta["action_repeat"] == get_task(task).action_repeat
        assert meta["training"]["steps"] > 0 and meta["training"]["train_s"] > 0


@pytest.mark.parametrize("task", LEARNED)
def test_loaded_expert_replays_its_recorded_short_returns(task):
    env = make_env(task)
    expert = make_expert(task, "learned", action_spec=env.action_spec, action_key=keys.ACTION)
    check = expert.metadata["check"]
    returns = short_horizon_returns(expert, task, steps=check["steps"], episodes=len(check["returns"]))
    # Same weights, same seeds: only float reassociation across machines may differ.
    assert returns == pytest.approx(check["returns"], rel=0.02, abs=1.0)


@pytest.mark.parametrize("task", LEARNED)
def test_learned_expert_labels_any_batch(task):
    env = make_env(task)
    expert = make_expert(task, "learned", action_spec=env.action_spec)
    obs_dim = env.observation_spec[keys.OBSERVATION].shape[-1]
    obs = torch.randn(4, 7, obs_dim, generator=torch.Generator().manual_seed(0)) * 3
    action = expert(TensorDict({keys.OBSERVATION: obs}, [4, 7]))[keys.EXPERT_ACTION]
    assert action.shape == (4, 7, env.action_spec.shape[-1]) and torch.isfinite(action).all()
    assert (action.abs() <= 1).all()
    row = expert(TensorDict({keys.OBSERVATION: obs[1, 2]}, []))[keys.EXPERT_ACTION]
    torch.testing.assert_close(row, action[1, 2])


def _copy_expert(tmp_path, task="cheetah_run"):
    src = learned_expert_path(task)
    tmp_path.mkdir(parents=True, exist_ok=True)
    dst = tmp_path / f"{task}.pt"
    shutil.copy(src, dst)
    shutil.copy(src.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


def test_wrong_task_is_refused(tmp_path):
    path = _copy_expert(tmp_path)
    spec = make_env("cheetah_run").action_spec
    with pytest.raises(ValueError, match="was trained on task 'cheetah_run', not 'walker_walk'"):
        LearnedExpert(spec, task="walker_walk", path=path)


def test_wrong_specs_are_refused(tmp_path):
    path = _copy_expert(tmp_path)
    meta = json.loads(path.with_suffix(".json").read_text())
    spec = make_env("cheetah_run").action_spec
    wrong_dim = dict(meta, obs_dim=meta["obs_dim"] + 1)
    path.with_suffix(".json").write_text(json.dumps(wrong_dim))
    with pytest.raises(ValueError, match="do not match their metadata"):
        LearnedExpert(spec, task="cheetah_run", path=path)
    with pytest.raises(ValueError, match="reads 18-dimensional observations, task 'cheetah_run' has 17"):
        LearnedExpert(spec, task="cheetah_run", path=path, observation_dim=17)
    wrong_bounds = dict(meta, action_low=[-2.0] * 6)
    path.with_suffix(".json").write_text(json.dumps(wrong_bounds))
    with pytest.raises(ValueError, match="has action bounds"):
        LearnedExpert(spec, task="cheetah_run", path=path)
    with pytest.raises(ValueError, match="has action bounds"):  # 6 action dimensions against reacher's 2
        LearnedExpert(make_env("reacher_hard").action_spec, task="cheetah_run", path=_copy_expert(tmp_path / "w"))


def test_kinds_are_explained():
    spec = make_env("cheetah_run").action_spec
    with pytest.raises(ValueError, match="has no scripted expert; its expert is learned: use expert=learned"):
        make_expert("cheetah_run", "scripted", action_spec=spec)
    with pytest.raises(ValueError, match="no learned expert is shipped for task 'cartpole_swingup'"):
        make_expert("cartpole_swingup", "learned", action_spec=make_env("cartpole_swingup").action_spec)
    with pytest.raises(ValueError, match="expert.path is for expert=learned only"):
        make_expert("cartpole_swingup", "scripted", action_spec=make_env("cartpole_swingup").action_spec,
                    path="x.pt")
    with pytest.raises(FileNotFoundError, match="no expert weights at"):
        make_expert("cheetah_run", "learned", action_spec=spec, path="missing.pt")
    # The imperfect kinds wrap the learned expert.
    delayed = make_expert("cheetah_run", "delayed", action_spec=spec, delay=2)
    assert type(delayed.base).__name__ == "LearnedExpert"


def test_learned_expert_is_a_policy_on_a_batch_of_envs():
    env = make_env("walker_walk")
    expert = make_expert("walker_walk", "learned", action_spec=env.action_spec, action_key=keys.ACTION)
    result = evaluate(expert, "walker_walk", episodes=2, seed=0, max_steps=50)
    assert result.episodes == 2 and all(r > 0 for r in result.returns)


SMALL = ["algo.rounds=2", "algo.labels_per_round=100", "algo.episode_steps=50", "algo.steps_per_round=20",
         "eval.episodes=2", "logger=none", "train.progress=false", "policy.num_cells=[32,32]", "env.num_envs=2",
         "env=cheetah_run", "expert=learned", "eval.sample=false"]


def _cfg(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=[*SMALL, *overrides])


@pytest.mark.parametrize("algo", ["bc", "dagger", "dart"])
def test_interactive_algorithms_run_with_the_learned_expert(tmp_path, algo):
    res = run(_cfg(f"algo={algo}"), tmp_path)
    assert res["data"]["expert_labels"] == 200
    assert res["expert"]["return_mean"] > res["random"]["return_mean"]


@pytest.mark.parametrize("policy", sorted(POLICIES))
def test_every_head_runs_dagger_with_the_learned_expert(tmp_path, policy):
    res = run(_cfg("algo=dagger", f"policy={policy}", "algo.rounds=1"), tmp_path)
    assert res["policy"] == policy and res["data"]["expert_labels"] == 100


def test_rounds_count_the_task_episode_length(tmp_path):
    """cheetah_run's episodes are 250 agent steps: a round of 500 labels is two whole episodes."""
    from torchrl_il.envs import episode_length

    assert episode_length("cheetah_run") == 250 and episode_length("walker_walk") == 500
    assert episode_length("cartpole_swingup") == 1000
    res = run(_cfg("algo=bc", "algo.labels_per_round=500", "algo.episode_steps=1000", "algo.rounds=1"), tmp_path)
    assert res["data"]["expert_labels"] == 500
