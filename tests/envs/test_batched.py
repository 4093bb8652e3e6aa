"""BatchedDMControlEnv against dm-control environments stepped by hand."""

import functools
from collections import OrderedDict

import numpy as np
import pytest
import torch
from dm_control import mujoco, suite
from dm_control.rl import control
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_il.envs.batched import BatchedDMControlEnv
from torchrl_il.keys import (
    ACTION,
    DONE,
    EPISODE_REWARD,
    IS_INIT,
    NEXT,
    OBSERVATION,
    REWARD,
    STEP_COUNT,
    TERMINATED,
    TRUNCATED,
)

NUM_ENVS = 3
SEED = 7

_SLIDER_XML = """
<mujoco>
  <option timestep="0.01"/>
  <worldbody>
    <body name="mass">
      <joint name="slide" type="slide" axis="1 0 0" damping="0.5"/>
      <geom type="sphere" size="0.05" mass="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="slide" gear="10" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


class _SliderTask(control.Task):
    """A mass on a rail that terminates (discount 0) once it leaves [-0.1, 0.1].

    Built from its own MJCF with the bare control.Task API, so it checks the
    env on a non-suite task, with a scalar and a two-axis observation entry,
    and with episodes that end by termination at different steps per seed.
    """

    def __init__(self, seed: int) -> None:
        self._random = np.random.RandomState(seed)

    def initialize_episode(self, physics) -> None:
        physics.data.qpos[:] = self._random.uniform(-0.08, 0.08, size=1)

    def before_step(self, action, physics) -> None:
        physics.set_control(action)

    def action_spec(self, physics):
        return mujoco.action_spec(physics)

    def get_observation(self, physics) -> OrderedDict:
        return OrderedDict(
            position=physics.data.qpos.copy(),
            speed=physics.data.qvel[0],
            frames=physics.data.xpos.copy(),
        )

    def get_reward(self, physics) -> float:
        return 1.0 - abs(float(physics.data.qpos[0]))

    def get_termination(self, physics):
        return 0.0 if abs(physics.data.qpos[0]) > 0.1 else None


def slider_env(seed: int) -> control.Environment:
    physics = mujoco.Physics.from_xml_string(_SLIDER_XML)
    return control.Environment(
        physics, _SliderTask(seed), time_limit=0.3, n_sub_steps=2
    )


def suite_fn(domain: str, task: str, time_limit: float):
    def env_fn(seed: int) -> control.Environment:
        return suite.load(
            domain, task, task_kwargs={"random": seed, "time_limit": time_limit}
        )

    return env_fn


# Episodes of at most 15 steps, so that 35 steps cross two episode ends.
ENV_FNS = {
    "cartpole_swingup": suite_fn("cartpole", "swingup", 0.15),
    "reacher_hard": suite_fn("reacher", "hard", 0.3),
    "walker_walk": suite_fn("walker", "walk", 0.375),
    "slider": slider_env,
}
EPISODE_STEPS = 15
NUM_STEPS = 35


def flat(env: control.Environment, observation) -> np.ndarray:
    return np.concatenate(
        [np.ravel(observation[key]) for key in env.observation_spec()]
    ).astype(np.float32)


def reference_rollout(env_fn, actions: torch.Tensor) -> dict[str, np.ndarray]:
    """Steps ``env_fn(SEED + i)`` by hand, resetting each as its episode ends."""
    num_steps, num_envs = actions.shape[:2]
    envs = [env_fn(SEED + i) for i in range(num_envs)]
    obs = np.stack([flat(env, env.reset().observation) for env in envs])
    record = {
        key: [] for key in ("obs", "next_obs", "reward", "terminated", "truncated")
    }
    for t in range(num_steps):
        record["obs"].append(obs.copy())
        next_obs, reward = np.empty_like(obs), np.empty(num_envs, np.float32)
        terminated, truncated = np.zeros(num_envs, bool), np.zeros(num_envs, bool)
        for i, env in enumerate(envs):
            timestep = env.step(actions[t, i].numpy())
            next_obs[i] = flat(env, timestep.observation)
            reward[i] = timestep.reward
            obs[i] = next_obs[i]
            if timestep.last():
                truncated[i] = timestep.discount == 1.0
                terminated[i] = not truncated[i]
                obs[i] = flat(env, env.reset().observation)
        record["next_obs"].append(next_obs)
        record["reward"].append(reward)
        record["terminated"].append(terminated)
        record["truncated"].append(truncated)
    return {key: np.stack(value, axis=1) for key, value in record.items()}


def rollout_fast(env: BatchedDMControlEnv, actions: torch.Tensor) -> TensorDict:
    """The Collector's path: step_and_maybe_reset."""
    tensordict = env.reset()
    steps = []
    for action in actions:
        tensordict.set(ACTION, action)
        tensordict, tensordict_ = env.step_and_maybe_reset(tensordict)
        steps.append(tensordict)
        tensordict = tensordict_
    return torch.stack(steps, dim=1)


def rollout_generic(env: BatchedDMControlEnv, actions: torch.Tensor) -> TensorDict:
    """EnvBase's public path: step, step_mdp, maybe_reset."""
    tensordict = env.reset()
    steps = []
    for action in actions:
        tensordict.set(ACTION, action)
        tensordict = env.step(tensordict)
        steps.append(tensordict)
        tensordict = env.maybe_reset(step_mdp(tensordict, exclude_action=False))
    return torch.stack(steps, dim=1)


def random_actions(env_fn, num_steps: int, num_envs: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(0)
    shape = (num_steps, num_envs, *env_fn(SEED).action_spec().shape)
    return torch.rand(shape, generator=generator) * 2 - 1


@functools.cache
def reference_for(name: str) -> tuple[torch.Tensor, dict[str, np.ndarray]]:
    """Random actions for ``NUM_ENVS`` envs of ``name`` and the hand-stepped rollout."""
    actions = random_actions(ENV_FNS[name], NUM_STEPS, NUM_ENVS)
    return actions, reference_rollout(ENV_FNS[name], actions)


def assert_bookkeeping(data: TensorDict) -> None:
    """is_init, step_count and episode_reward as the TorchRL transforms set them."""
    done = data[NEXT, DONE].squeeze(-1)
    reward = data[NEXT, REWARD].squeeze(-1)
    for i in range(data.shape[0]):
        count, total = 0, torch.zeros((), dtype=torch.float32)
        for t in range(data.shape[1]):
            assert data[IS_INIT][i, t].item() == (count == 0)
            assert data[STEP_COUNT][i, t].item() == count
            assert data[EPISODE_REWARD][i, t].item() == total.item()
            count, total = count + 1, total + reward[i, t]
            assert not data[NEXT, IS_INIT][i, t].item()
            assert data[NEXT, STEP_COUNT][i, t].item() == count
            assert data[NEXT, EPISODE_REWARD][i, t].item() == total.item()
            if done[i, t]:
                count, total = 0, torch.zeros((), dtype=torch.float32)


@pytest.mark.parametrize("name", list(ENV_FNS))
@pytest.mark.parametrize("rollout", [rollout_fast, rollout_generic])
def test_matches_dm_control_exactly(name, rollout):
    actions, expected = reference_for(name)
    data = rollout(BatchedDMControlEnv(ENV_FNS[name], NUM_ENVS, seed=SEED), actions)

    assert data[NEXT, DONE].sum() >= 2 * NUM_ENVS, "the rollout must cross episode ends"
    np.testing.assert_array_equal(data[OBSERVATION].numpy(), expected["obs"])
    np.testing.assert_array_equal(data[NEXT, OBSERVATION].numpy(), expected["next_obs"])
    np.testing.assert_array_equal(data[NEXT, REWARD].squeeze(-1).numpy(), expected["reward"])
    terminated = data[NEXT, TERMINATED].squeeze(-1).numpy()
    truncated = data[NEXT, TRUNCATED].squeeze(-1).numpy()
    np.testing.assert_array_equal(terminated, expected["terminated"])
    np.testing.assert_array_equal(truncated, expected["truncated"])
    np.testing.assert_array_equal(
        data[NEXT, DONE].squeeze(-1).numpy(), terminated | truncated
    )
    assert_bookkeeping(data)


def test_time_limit_truncates_and_termination_terminates():
    # As TorchRL's DMControlEnv: discount 1 at the time limit is a truncation,
    # discount 0 from get_termination a termination.
    suite_data = rollout_fast(
        BatchedDMControlEnv(ENV_FNS["cartpole_swingup"], 2, seed=SEED),
        torch.zeros(NUM_STEPS, 2, 1),
    )
    at_limit = suite_data[NEXT, STEP_COUNT] == EPISODE_STEPS
    assert at_limit.any()
    assert torch.equal(suite_data[NEXT, TRUNCATED], at_limit)
    assert not suite_data[NEXT, TERMINATED].any()

    slider_data = rollout_fast(
        BatchedDMControlEnv(slider_env, 2, seed=SEED), torch.ones(NUM_STEPS, 2, 1)
    )
    at_limit = slider_data[NEXT, STEP_COUNT] == EPISODE_STEPS
    left_rail = slider_data[NEXT, OBSERVATION][..., :1].abs() > 0.1
    assert left_rail.any()
    assert torch.equal(slider_data[NEXT, TERMINATED], left_rail & ~at_limit)
    assert torch.equal(slider_data[NEXT, TRUNCATED], at_limit)


@pytest.mark.parametrize("name", ["cartpole_swingup", "slider"])
def test_specs(name):
    check_env_specs(BatchedDMControlEnv(ENV_FNS[name], NUM_ENVS, seed=SEED))


def test_partial_reset_resets_only_the_masked_envs():
    env = BatchedDMControlEnv(ENV_FNS["cartpole_swingup"], NUM_ENVS, seed=SEED)
    tensordict = env.reset()
    for _ in range(5):
        tensordict.set(ACTION, torch.full((NUM_ENVS, 1), 0.5))
        tensordict = step_mdp(env.step(tensordict))
    before = tensordict.clone()
    mask = torch.tensor([True, False, True])
    tensordict.set("_reset", mask.unsqueeze(-1))
    after = env.reset(tensordict)

    fresh = reset_after_steps(
        ENV_FNS["cartpole_swingup"], [SEED, SEED + 2], np.array([0.5]), steps=5
    )
    np.testing.assert_array_equal(after[OBSERVATION][mask].numpy(), fresh)
    assert torch.equal(after[OBSERVATION][1], before[OBSERVATION][1])
    assert after[IS_INIT].squeeze(-1).tolist() == mask.tolist()
    assert after[STEP_COUNT].squeeze(-1).tolist() == [0, 5, 0]
    assert after[EPISODE_REWARD][mask].eq(0).all()
    assert after[EPISODE_REWARD][1].item() > 0
    # The env that was not reset steps on from where it was.
    after.set(ACTION, torch.zeros(NUM_ENVS, 1))
    assert env.step(after)[NEXT, STEP_COUNT].squeeze(-1).tolist() == [1, 6, 1]


def reset_after_steps(env_fn, seeds: list[int], action: np.ndarray, steps: int):
    """Observations of a second reset, after ``steps`` steps from the first."""
    observations = []
    for seed in seeds:
        env = env_fn(seed)
        env.reset()
        for _ in range(steps):
            env.step(action)
        observations.append(flat(env, env.reset().observation))
    return np.stack(observations)


def test_set_seed_is_deterministic():
    actions = random_actions(ENV_FNS["reacher_hard"], 10, NUM_ENVS)
    observations = []
    for build_seed, seed in [(0, SEED), (SEED, SEED), (0, SEED + 1)]:
        env = BatchedDMControlEnv(ENV_FNS["reacher_hard"], NUM_ENVS, seed=build_seed)
        env.set_seed(seed)
        observations.append(rollout_fast(env, actions)[NEXT, OBSERVATION])
    assert torch.equal(observations[0], observations[1])
    assert not torch.equal(observations[0], observations[2])
    # set_seed resets, as DMControlEnv's does, so the rollout's own reset
    # starts the second episode of env_fn(seed + i).
    expected = []
    for i in range(NUM_ENVS):
        env = ENV_FNS["reacher_hard"](SEED + i)
        env.reset()
        env.reset()
        expected.append(flat(env, env.step(actions[0, i].numpy()).observation))
    np.testing.assert_array_equal(observations[0][:, 0].numpy(), np.stack(expected))


def test_collector_auto_resets_envs_that_end_at_different_steps():
    env = BatchedDMControlEnv(slider_env, NUM_ENVS, seed=SEED)
    push = TensorDictModule(
        lambda observation: torch.ones(observation.shape[0], 1),
        in_keys=[OBSERVATION],
        out_keys=[ACTION],
    )
    collector = Collector(
        env, push, frames_per_batch=NUM_ENVS * 10, total_frames=NUM_ENVS * 30
    )
    data = torch.cat(list(collector), dim=1)
    collector.shutdown()
    expected = reference_rollout(slider_env, torch.ones(30, NUM_ENVS, 1))

    # The sliders start at different places, so they end at different steps.
    done = data[NEXT, DONE].squeeze(-1)
    first_done = [int(row.nonzero()[0]) for row in done]
    assert len(set(first_done)) > 1
    np.testing.assert_array_equal(data[OBSERVATION].numpy(), expected["obs"])
    np.testing.assert_array_equal(data[NEXT, OBSERVATION].numpy(), expected["next_obs"])
    np.testing.assert_array_equal(data[NEXT, REWARD].squeeze(-1).numpy(), expected["reward"])
    np.testing.assert_array_equal(done.numpy(), expected["terminated"] | expected["truncated"])
    assert_bookkeeping(data)
    # A new trajectory id starts right after each end.
    traj_ids = data["collector", "traj_ids"]
    for i, t in enumerate(first_done):
        assert traj_ids[i, t + 1] != traj_ids[i, t]


def test_is_the_fast_path_of_serial_env():
    """``make_env(task, num_envs=n)`` steps as TorchRL's ``SerialEnv`` over ``make_env(task, seed=seed + i)``."""
    from torchrl.envs import SerialEnv

    from torchrl_il.envs import make_env

    task, steps = "cartpole_balance", 12
    batched = make_env(task, seed=SEED, num_envs=2)
    serial = SerialEnv(2, [functools.partial(make_env, task, seed=SEED + i) for i in range(2)])
    actions = torch.rand(steps, 2, *batched.action_spec.shape[1:], generator=torch.Generator().manual_seed(0)) * 2 - 1
    fast, stock = batched.reset(), serial.reset()
    torch.testing.assert_close(fast[OBSERVATION], stock[OBSERVATION])
    for action in actions:
        fast = batched.step(fast.set(ACTION, action))
        stock = serial.step(stock.set(ACTION, action))
        for key in ((NEXT, OBSERVATION), (NEXT, REWARD), (NEXT, DONE), (NEXT, STEP_COUNT), (NEXT, EPISODE_REWARD)):
            torch.testing.assert_close(fast[key].to(stock[key].dtype), stock[key], msg=str(key))
        fast, stock = step_mdp(fast), step_mdp(stock)
    serial.close()
    batched.close()
