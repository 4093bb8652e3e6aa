import subprocess
import sys

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_il import keys
from torchrl_il.envs import TaskSpec, get_task, list_tasks, make_env, register_task, suite_builder

BUILTIN = [
    "cartpole_balance",
    "cartpole_swingup",
    "pendulum_swingup",
    "point_mass_easy",
    "reacher_easy",
    "reacher_hard",
]


def test_builtin_tasks_registered():
    assert set(BUILTIN) <= set(list_tasks())


def test_unknown_task_names_choices():
    with pytest.raises(ValueError, match="unknown task 'nope'; valid tasks: .*cartpole_balance"):
        get_task("nope")


def test_double_registration_refused():
    with pytest.raises(ValueError, match="already registered"):
        register_task(get_task("cartpole_balance"))


@pytest.mark.parametrize("task", list_tasks())
@pytest.mark.parametrize("num_envs", [None, 3])
def test_task_contract(task, num_envs):
    env = make_env(task, seed=3, num_envs=num_envs)
    check_env_specs(env)
    td = env.rollout(5)
    obs = td.get(keys.OBSERVATION)
    assert obs.dtype == torch.float32
    assert td.get(keys.ACTION).dtype == torch.float32
    steps = td.get((keys.NEXT, keys.STEP_COUNT)).squeeze(-1)
    assert steps.reshape(-1, 5)[0].tolist() == [1, 2, 3, 4, 5]
    assert td.get(keys.IS_INIT).reshape(-1, 5)[:, 0].all()
    assert not td.get(keys.IS_INIT).reshape(-1, 5)[:, 1:].any()
    rewards = td.get((keys.NEXT, keys.REWARD)).reshape(-1, 5)
    ep = td.get((keys.NEXT, keys.EPISODE_REWARD)).reshape(-1, 5)
    torch.testing.assert_close(ep, rewards.cumsum(-1))


@pytest.mark.parametrize("task", list_tasks())
def test_seeded_reset_is_deterministic(task):
    a = make_env(task, seed=7).reset().get(keys.OBSERVATION)
    b = make_env(task, seed=7).reset().get(keys.OBSERVATION)
    c = make_env(task, seed=8).reset().get(keys.OBSERVATION)
    torch.testing.assert_close(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize("task", ["cartpole_swingup", "reacher_hard"])
def test_single_and_batched_paths_agree(task):
    """Env i of the batched path is the single env seeded seed + i."""
    batched = make_env(task, seed=11, num_envs=2)
    single = make_env(task, seed=12)
    torch.testing.assert_close(
        batched.reset().get(keys.OBSERVATION)[1], single.reset().get(keys.OBSERVATION)
    )


def test_custom_task_registration_is_one_call():
    spec = TaskSpec(
        "cartpole_two_poles_test",
        suite_builder("cartpole", "two_poles"),
        expert=lambda: (lambda obs: torch.zeros(*obs.shape[:-1], 1)),
    )
    register_task(spec)
    env = make_env("cartpole_two_poles_test", seed=0)
    assert env.rollout(2).get(keys.OBSERVATION).shape[-1] == 8


@pytest.mark.slow
def test_building_a_suite_task_prints_nothing():
    """dm-control's notice about its own cheetah model (``settotalmass``) is no line for a user."""
    code = "from torchrl_il.envs import make_env; make_env('cheetah_run').rollout(2)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout == "" and done.stderr == ""
