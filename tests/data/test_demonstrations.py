import json

import pytest
import torch

from torchrl_il import keys
from torchrl_il.collectors import collect_demonstrations
from torchrl_il.data import DatasetMismatchError, load_demonstrations, save_demonstrations, split_by_episode
from torchrl_il.envs import make_env
from torchrl_il.experts import make_expert

TASK = "point_mass_easy"


@pytest.fixture(scope="module")
def demos():
    expert = make_expert(TASK, action_spec=make_env(TASK).action_spec)
    return collect_demonstrations(TASK, expert, 5, seed=40, num_envs=2)


def test_save_load_roundtrip(demos, tmp_path):
    path = save_demonstrations(demos, tmp_path / "ds")
    meta = json.loads((path / "metadata.json").read_text())
    assert meta["task"] == TASK and meta["episodes"] == 5
    assert meta["specs"]["observation_shape"] == [4] and meta["specs"]["action_shape"] == [2]
    assert "library_version" in meta and meta["expert"] == "scripted"
    loaded = load_demonstrations(path, task=TASK, env=make_env(TASK))
    for key in (keys.OBSERVATION, keys.EXPERT_ACTION, keys.EPISODE, (keys.NEXT, keys.REWARD)):
        torch.testing.assert_close(loaded.data.get(key), demos.data.get(key))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


def test_save_refuses_to_overwrite(demos, tmp_path):
    save_demonstrations(demos, tmp_path / "ds")
    with pytest.raises(FileExistsError, match="already exists"):
        save_demonstrations(demos, tmp_path / "ds")


def test_dataset_from_another_task_is_refused(demos, tmp_path):
    path = save_demonstrations(demos, tmp_path / "ds")
    with pytest.raises(DatasetMismatchError, match="collected on task 'point_mass_easy', not 'reacher_easy'"):
        load_demonstrations(path, task="reacher_easy")
    with pytest.raises(DatasetMismatchError, match="observation_shape=\\[4\\], the task has \\[6\\]"):
        load_demonstrations(path, env=make_env("reacher_easy"))


def test_not_a_dataset(tmp_path):
    with pytest.raises(FileNotFoundError, match="is not a demonstration dataset"):
        load_demonstrations(tmp_path)


def test_split_is_by_whole_episodes(demos):
    train, val = split_by_episode(demos, 2)
    train_eps = set(train.get(keys.EPISODE).tolist())
    val_eps = set(val.get(keys.EPISODE).tolist())
    assert train_eps == {0, 1, 2} and val_eps == {3, 4}
    assert len(train) + len(val) == len(demos)
    assert split_by_episode(demos, 0)[1] is None
    with pytest.raises(ValueError, match="val_episodes must be in"):
        split_by_episode(demos, 5)
