"""PreviousAction and the observation layout of the registered tasks."""

from collections import OrderedDict

import numpy as np
import pytest
import torch
from dm_control import mujoco, suite
from dm_control.rl import control
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Unbounded
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_il import keys
from torchrl_il.envs import (
    BatchedDMControlEnv,
    TaskSpec,
    get_task,
    list_tasks,
    make_env,
    registry,
)
from torchrl_il.envs.registry import observation_layout, velocity_dims
from torchrl_il.envs.transforms import PreviousAction

NUM_ENVS = 3


def varied_length_cartpole(seed: int) -> control.Environment:
    """Cartpole swing-up whose episodes last ``3 + seed`` steps (0.01 s per step)."""
    time_limit = 0.01 * (3 + seed) - 1e-6
    return suite.load("cartpole", "swingup", task_kwargs={"random": seed, "time_limit": time_limit})


def varied_length_env() -> TransformedEnv:
    """As ``make_env(..., num_envs=3, previous_action=True)`` builds it, with episode
    lengths 3, 4 and 5 so that the environments reset at different steps."""
    return TransformedEnv(
        BatchedDMControlEnv(varied_length_cartpole, NUM_ENVS, seed=0), PreviousAction()
    )


def assert_previous_action(data: TensorDict) -> None:
    """``prev_action`` is zero at each episode start and the last action otherwise.

    ``data`` is ``[num_envs, T]``; an episode starts at ``t = 0`` and right after a done.
    """
    done = data[keys.NEXT, keys.DONE].squeeze(-1)
    start = torch.ones_like(done)
    start[:, 1:] = done[:, :-1]
    assert torch.equal(data[keys.IS_INIT].squeeze(-1), start)
    action = data[keys.ACTION]
    last_action = torch.cat([torch.zeros_like(action[:, :1]), action[:, :-1]], dim=1)
    expected = torch.where(start.unsqueeze(-1), torch.zeros_like(action), last_action)
    prev_action = data[keys.PREV_ACTION]
    assert prev_action.dtype == torch.float32
    assert torch.equal(prev_action, expected)
    assert torch.equal(data[keys.NEXT, keys.PREV_ACTION], action)
    # The boundary cases really are there: an action that is not zero would leak.
    assert action[:, :-1][done[:, :-1]].ne(0).all()


def assert_ends_at_different_steps(data: TensorDict) -> None:
    done = data[keys.NEXT, keys.DONE].squeeze(-1)
    first_done = [int(row.nonzero()[0]) for row in done]
    assert len(set(first_done)) == NUM_ENVS
    assert (done.sum(-1) >= 2).all(), "each env must cross several episode ends"


def test_single_env_prev_action_is_the_last_action():
    env = make_env("cartpole_swingup", seed=0, previous_action=True)
    data = env.rollout(6)
    assert data[keys.PREV_ACTION][0].eq(0).all()
    assert torch.equal(data[keys.PREV_ACTION][1:], data[keys.ACTION][:-1])
    assert torch.equal(data[keys.NEXT, keys.PREV_ACTION], data[keys.ACTION])
    assert data[keys.ACTION].ne(0).all()
    # A new episode starts from zeros again.
    assert env.reset()[keys.PREV_ACTION].eq(0).all()


def test_single_env_observation_is_unchanged():
    plain = make_env("reacher_hard", seed=4)
    with_prev = make_env("reacher_hard", seed=4, previous_action=True)
    torch.manual_seed(0)
    a = plain.rollout(4)
    torch.manual_seed(0)
    b = with_prev.rollout(4)
    assert torch.equal(a[keys.OBSERVATION], b[keys.OBSERVATION])
    assert torch.equal(a[keys.NEXT, keys.OBSERVATION], b[keys.NEXT, keys.OBSERVATION])
    assert set(b.keys(True, True)) - set(a.keys(True, True)) == {
        keys.PREV_ACTION,
        (keys.NEXT, keys.PREV_ACTION),
    }


@pytest.mark.parametrize("num_envs", [None, NUM_ENVS])
def test_observation_spec_holds_prev_action(num_envs):
    env = make_env("reacher_hard", seed=0, num_envs=num_envs, previous_action=True)
    spec = env.observation_spec[keys.PREV_ACTION]
    assert isinstance(spec, Unbounded)
    assert spec.dtype == torch.float32
    assert spec.shape == env.action_spec.shape
    assert env.observation_spec[keys.OBSERVATION].shape[-1] == 6
    check_env_specs(env)


def test_default_env_has_no_prev_action():
    assert keys.PREV_ACTION not in make_env("cartpole_swingup").observation_spec
    batched = make_env("cartpole_swingup", num_envs=2)
    assert type(batched) is BatchedDMControlEnv
    assert keys.PREV_ACTION not in batched.observation_spec


def test_batched_make_env_rollout_crosses_episode_ends():
    env = make_env(
        "cartpole_swingup", seed=0, num_envs=2, max_episode_steps=3, previous_action=True
    )
    data = env.rollout(8, break_when_any_done=False)
    assert data[keys.NEXT, keys.DONE].sum() == 2 * 2
    assert_previous_action(data)


def test_batched_rollout_resets_prev_action_per_env():
    torch.manual_seed(0)
    data = varied_length_env().rollout(12, break_when_any_done=False)
    assert_ends_at_different_steps(data)
    assert_previous_action(data)


def test_collector_resets_prev_action_per_env():
    torch.manual_seed(0)
    env = varied_length_env()
    collector = Collector(
        env, None, frames_per_batch=NUM_ENVS * 7, total_frames=NUM_ENVS * 14
    )
    data = torch.cat(list(collector), dim=1)
    collector.shutdown()
    assert_ends_at_different_steps(data)
    # The collector's batches are contiguous in time, so the check runs across them.
    assert_previous_action(data)


def test_partial_reset_zeros_only_the_reset_envs():
    env = varied_length_env()
    tensordict = env.reset()
    tensordict.set(keys.ACTION, torch.tensor([[0.5], [-0.25], [0.75]]))
    tensordict = step_mdp(env.step(tensordict))
    tensordict.set("_reset", torch.tensor([[True], [False], [True]]))
    after = env.reset(tensordict)
    assert after[keys.PREV_ACTION].squeeze(-1).tolist() == [0.0, -0.25, 0.0]
    assert after[keys.IS_INIT].squeeze(-1).tolist() == [True, False, True]


def test_reset_hook_keeps_prev_action_of_envs_that_do_not_reset():
    # TransformedEnv hands the transform only the reset mask; given the previous
    # values too, the transform keeps them where the mask is off.
    env = varied_length_env()
    transform = env.transform
    reset = torch.tensor([[False], [True], [False]])
    tensordict = TensorDict(
        {"_reset": reset, keys.PREV_ACTION: torch.tensor([[0.5], [-0.25], [0.75]])},
        batch_size=[NUM_ENVS],
    )
    tensordict_reset = TensorDict({keys.IS_INIT: reset}, batch_size=[NUM_ENVS])
    out = transform._reset(tensordict, tensordict_reset)
    assert out[keys.PREV_ACTION].squeeze(-1).tolist() == [0.5, 0.0, 0.75]
    # is_init alone marks an environment as reset, too.
    tensordict_reset = TensorDict(
        {keys.IS_INIT: torch.tensor([[True], [True], [False]])}, batch_size=[NUM_ENVS]
    )
    out = transform._reset(tensordict, tensordict_reset)
    assert out[keys.PREV_ACTION].squeeze(-1).tolist() == [0.0, 0.0, 0.75]


def dm_control_observation(task: str, seed: int) -> OrderedDict:
    return get_task(task).builder(seed).reset().observation


@pytest.mark.parametrize("task", list_tasks("dm_control"))
def test_observation_layout_tiles_the_observation(task):
    layout = observation_layout(task)
    dm_spec = get_task(task).builder(0).observation_spec()
    assert list(layout) == list(dm_spec)
    start = 0
    for key, columns in layout.items():
        assert columns.start == start
        assert columns.stop - columns.start == max(int(np.prod(dm_spec[key].shape)), 1)
        start = columns.stop
    single = make_env(task, seed=0)
    batched = make_env(task, seed=0, num_envs=1)
    assert single.observation_spec[keys.OBSERVATION].shape[-1] == start
    assert batched.observation_spec[keys.OBSERVATION].shape[-1] == start
    # Both forms of make_env concatenate in this order.
    assert single.transform[0].in_keys == list(layout)
    assert [(key, columns) for key, columns, _ in batched._obs_layout] == list(layout.items())


@pytest.mark.parametrize("task", list_tasks("dm_control"))
@pytest.mark.parametrize("num_envs", [None, 1])
def test_observation_layout_matches_dm_control_values(task, num_envs):
    seed = 3
    observation = make_env(task, seed=seed, num_envs=num_envs).reset()[keys.OBSERVATION]
    observation = observation.reshape(-1)
    expected = dm_control_observation(task, seed)
    for key, columns in observation_layout(task).items():
        np.testing.assert_array_equal(
            observation[columns].numpy(), np.ravel(expected[key]).astype(np.float32)
        )


@pytest.mark.parametrize("num_envs", [None, 2])
def test_observation_layout_of_a_torchrl_task(num_envs):
    assert observation_layout("gym_pendulum") == {"observation": slice(0, 3)}
    assert velocity_dims("gym_pendulum") == []
    env = make_env("gym_pendulum", seed=0, num_envs=num_envs)
    assert env.observation_spec[keys.OBSERVATION].shape[-1] == 3


def test_observation_layout_of_cartpole():
    assert observation_layout("cartpole_swingup") == {
        "position": slice(0, 3),
        "velocity": slice(3, 5),
    }


def test_velocity_dims():
    assert velocity_dims("cartpole_swingup") == [3, 4]
    assert velocity_dims("reacher_hard") == [4, 5]
    assert velocity_dims("pendulum_swingup") == [2]


def test_unknown_task_is_one_line_error():
    for function in (observation_layout, velocity_dims):
        with pytest.raises(ValueError, match=r"^unknown task 'nope'; valid tasks: [^\n]*$"):
            function("nope")


_SLIDER_XML = """
<mujoco>
  <worldbody>
    <body name="mass">
      <joint name="slide" type="slide" axis="1 0 0"/>
      <geom type="sphere" size="0.05" mass="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="slide" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


class _SliderTask(control.Task):
    """A scalar, a vector and a two-axis observation entry, none named velocity."""

    def initialize_episode(self, physics) -> None:
        physics.data.qpos[:] = 0.01

    def before_step(self, action, physics) -> None:
        physics.set_control(action)

    def action_spec(self, physics):
        return mujoco.action_spec(physics)

    def get_observation(self, physics) -> OrderedDict:
        return OrderedDict(
            speed=physics.data.qvel[0],
            position=physics.data.qpos.copy(),
            frames=physics.data.xpos.copy(),
        )

    def get_reward(self, physics) -> float:
        return 0.0


def slider_env(seed: int) -> control.Environment:
    return control.Environment(mujoco.Physics.from_xml_string(_SLIDER_XML), _SliderTask())


def test_observation_layout_of_scalar_and_multi_axis_entries(monkeypatch):
    name = "slider_layout_test"
    monkeypatch.setitem(registry._TASKS, name, TaskSpec(name, slider_env, expert=lambda: None))
    layout = observation_layout(name)
    assert layout == {"speed": slice(0, 1), "position": slice(1, 2), "frames": slice(2, 8)}
    assert velocity_dims(name) == []
    batched = BatchedDMControlEnv(slider_env, 1)
    assert [(key, columns) for key, columns, _ in batched._obs_layout] == list(layout.items())
