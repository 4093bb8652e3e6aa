import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_il import keys
from torchrl_il.envs import (
    EnvPool,
    TaskSpec,
    episode_length,
    get_task,
    gym_task,
    list_tasks,
    make_env,
    register_task,
    rollout_steps,
    suite_builder,
    torchrl_task,
)
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import make_expert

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


@pytest.mark.parametrize("task", ["cartpole_swingup", "reacher_hard", "gym_pendulum"])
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


def test_list_tasks_by_backend():
    assert list_tasks("torchrl") == ["gym_pendulum"]
    assert set(list_tasks("dm_control")) | {"gym_pendulum"} == set(list_tasks())
    with pytest.raises(ValueError, match="unknown backend 'gym'; valid backends: dm_control, torchrl"):
        list_tasks("gym")


def test_gym_pendulum_is_gymnasiums_pendulum():
    assert get_task("gym_pendulum").backend == "torchrl" and not get_task("gym_pendulum").has_physics
    assert episode_length("gym_pendulum") == 200 and rollout_steps("gym_pendulum") == 200
    td = make_env("gym_pendulum", seed=0, num_envs=2).rollout(201, break_when_any_done=False)
    assert td.get((keys.NEXT, keys.TRUNCATED)).squeeze(-1)[:, 199].all()
    assert td.get(keys.IS_INIT).squeeze(-1)[:, 200].all()  # the next episode starts in place
    assert td.get(keys.STEP_COUNT).squeeze(-1)[:, 200].eq(0).all()


def test_a_torchrl_batch_cuts_episodes_and_resets_each_env_alone():
    env = make_env("gym_pendulum", seed=0, num_envs=2, max_episode_steps=7)
    td = env.rollout(15, break_when_any_done=False)
    assert td.get((keys.NEXT, keys.TRUNCATED)).squeeze(-1)[0].nonzero().flatten().tolist() == [6, 13]
    td = env.reset()
    td.set(keys.ACTION, torch.zeros(2, 1))
    td = env.step(td).get(keys.NEXT).exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)
    before = td.get(keys.OBSERVATION).clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    after = env.reset(td)
    assert after.get(keys.IS_INIT).squeeze(-1).tolist() == [True, False]
    assert after.get(keys.STEP_COUNT).squeeze(-1).tolist() == [0, 1]
    assert torch.equal(after.get(keys.OBSERVATION)[1], before[1])


def test_a_pooled_torchrl_batch_is_reseeded_like_a_fresh_one():
    with EnvPool() as pool:
        first = pool.get("gym_pendulum", seed=0, num_envs=3).reset().get(keys.OBSERVATION)
        again = pool.get("gym_pendulum", seed=5, num_envs=3)
        assert pool.builds == 1
        torch.testing.assert_close(again.reset().get(keys.OBSERVATION),
                                   make_env("gym_pendulum", seed=5, num_envs=3).reset().get(keys.OBSERVATION))
        assert not torch.equal(first, again.reset().get(keys.OBSERVATION))


def test_any_torchrl_env_registers_in_one_call_and_batches_in_a_serial_env():
    """A TorchRL env factory with no batch builder of its own: its batch is TorchRL's SerialEnv."""
    from torchrl.envs import GymEnv, SerialEnv

    register_task(torchrl_task("pendulum_serial_test", lambda: GymEnv("Pendulum-v1"),
                               expert=lambda obs: (-2.0 * obs[..., 1:2] - obs[..., 2:]).clamp(-2, 2)))
    env = make_env("pendulum_serial_test", seed=11, num_envs=2)
    assert isinstance(env.base_env, SerialEnv)
    torch.testing.assert_close(env.reset().get(keys.OBSERVATION),
                               make_env("gym_pendulum", seed=11, num_envs=2).reset().get(keys.OBSERVATION))
    check_env_specs(env)
    expert = make_expert("pendulum_serial_test", action_spec=env.action_spec, action_key=keys.ACTION)
    assert evaluate(expert, env, task="pendulum_serial_test", max_steps=5).episodes == 2
    assert episode_length("pendulum_serial_test") == 200


def test_a_tensordict_module_is_an_expert_and_a_time_limit_cuts_episodes():
    from tensordict.nn import TensorDictModule

    module = TensorDictModule(lambda obs: obs[..., 2:].neg().clamp(-2, 2), in_keys=["observation"],
                              out_keys=["action"])
    register_task(gym_task("pendulum_module_test", "Pendulum-v1", expert=module, time_limit=20))
    assert episode_length("pendulum_module_test") == 20
    env = make_env("pendulum_module_test", seed=0)
    td = env.rollout(25, break_when_any_done=False)
    assert td.get((keys.NEXT, keys.TRUNCATED)).squeeze(-1).nonzero().flatten().tolist() == [19]
    expert = make_expert("pendulum_module_test", action_spec=env.action_spec)
    labelled = expert(env.reset())
    torch.testing.assert_close(labelled.get(keys.EXPERT_ACTION), labelled.get(keys.OBSERVATION)[2:].neg())


def test_torchrl_only_fields_are_refused_on_a_dm_control_task():
    with pytest.raises(ValueError, match="batch_builder, time_limit and control_rate are for backend='torchrl'"):
        TaskSpec("x", suite_builder("cartpole", "balance"), time_limit=10)
    with pytest.raises(ValueError, match="unknown backend 'jax'; valid backends: dm_control, torchrl"):
        TaskSpec("x", suite_builder("cartpole", "balance"), backend="jax")


@pytest.mark.slow
def test_building_a_gym_task_prints_nothing():
    code = "from torchrl_il.envs import make_env; make_env('gym_pendulum').rollout(2); " \
           "make_env('gym_pendulum', num_envs=2).rollout(2)"
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": root}  # this checkout's package, wherever the interpreter's is
    done = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True, text=True,
                          check=True, env=env)
    assert done.stdout == "" and done.stderr == ""
