"""The fast paths of the batched environment give the values of the plain one, bit for bit.

The shortcuts are checked on every registered dm-control task: the batch forms of the rewards
and observations with the physics stepped by direct MuJoCo calls, a batch built by
copying the first environment's compiled model, and a batch re-seeded in place
rather than rebuilt.
"""

import pytest
import torch
from dm_control.rl import control

from torchrl_il.envs import BatchedDMControlEnv, get_task, list_tasks
from torchrl_il.envs.batch_forms import batch_form

STEPS = 130  # two resets at the 60-step cut


def _plain(task: str, seed: int, num_envs: int = 3) -> BatchedDMControlEnv:
    builder = get_task(task).builder
    # A plain function: not marked, so every environment is built by the builder.
    return BatchedDMControlEnv(lambda s: builder(s), num_envs, seed=seed, max_episode_steps=60, fast_paths=False)


def _fast(task: str, seed: int, num_envs: int = 3) -> BatchedDMControlEnv:
    return BatchedDMControlEnv(get_task(task).builder, num_envs, seed=seed, max_episode_steps=60)


def _rollout(env: BatchedDMControlEnv) -> torch.Tensor:
    generator = torch.Generator().manual_seed(0)
    low, high = env.action_spec.space.low, env.action_spec.space.high

    def policy(td):
        return td.set("action", low + (high - low) * torch.rand(low.shape, generator=generator))

    return env.rollout(STEPS, policy, break_when_any_done=False)


def _assert_same(a, b) -> None:
    for key in ("observation", ("next", "observation"), ("next", "reward"), ("next", "done"), "is_init"):
        assert torch.equal(a.get(key), b.get(key)), key


@pytest.mark.parametrize("task", list_tasks("dm_control"))
def test_fast_batch_equals_the_plain_one(task):
    _assert_same(_rollout(_fast(task, seed=5)), _rollout(_plain(task, seed=5)))


@pytest.mark.parametrize("task", list_tasks("dm_control"))
def test_reseeded_batch_equals_a_fresh_one(task):
    env = _fast(task, seed=5)
    _rollout(env)
    env.reseed(11)
    _assert_same(_rollout(env), _rollout(_plain(task, seed=11)))


@pytest.mark.parametrize("task", ["cartpole_swingup", "cartpole_balance", "pendulum_swingup", "reacher_hard",
                                  "reacher_easy", "point_mass_easy"])
def test_suite_tasks_have_a_batch_form(task):
    env = _fast(task, seed=0)
    assert env._batch_form is not None


def test_copied_batch_compiles_once(monkeypatch):
    calls = []
    builder = get_task("cartpole_swingup").builder

    def counted(seed):
        calls.append(seed)
        return builder(seed)

    counted.seeds_task_only = True
    env = BatchedDMControlEnv(counted, 4, seed=3)
    assert calls == [3]
    env.reseed(8)
    assert calls == [3]
    assert isinstance(env._envs[1], control.Environment)


def test_tasks_configured_apart_get_no_form():
    from dm_control import suite

    envs = [suite.load("cartpole", "balance"), suite.load("cartpole", "balance_sparse")]
    assert batch_form(envs, {"position": slice(0, 3), "velocity": slice(3, 5)}) is None


@pytest.mark.parametrize("fast", [True, False])
def test_a_diverging_simulation_raises_physics_error(fast):
    import numpy as np

    env = BatchedDMControlEnv(get_task("cartpole_swingup").builder, 3, fast_paths=fast)
    td = env.reset()
    env._envs[1].physics.data.qvel[:] = np.inf
    with pytest.raises(control.PhysicsError, match="Physics state is invalid"):
        env.step(td.set("action", torch.zeros(3, 1)))
