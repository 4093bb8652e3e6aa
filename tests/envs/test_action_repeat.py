"""Action repeat: one agent step is ``repeat`` control steps, rewards summed."""

import numpy as np
import pytest
from dm_control import suite

from torchrl_il import keys
from torchrl_il.envs import get_task, make_env
from torchrl_il.envs.action_repeat import RepeatedActionTask, repeated_suite_builder


@pytest.mark.parametrize("repeat", [1, 3])
def test_repeat_sums_the_rewards_of_the_plain_task(repeat):
    plain = suite.load("cheetah", "run", task_kwargs={"random": 5})
    repeated = repeated_suite_builder("cheetah", "run", repeat)(5)
    rng = np.random.default_rng(0)
    a, b = plain.reset(), repeated.reset()
    np.testing.assert_array_equal(a.observation["position"], b.observation["position"])
    for _ in range(6):
        action = rng.uniform(-1, 1, size=plain.action_spec().shape)
        total = 0.0
        for _ in range(repeat):
            a = plain.step(action)
            total += a.reward
        b = repeated.step(action)
        assert b.reward == pytest.approx(total, rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(a.observation["velocity"], b.observation["velocity"])


def test_episode_length_is_divided_by_the_repeat():
    env = repeated_suite_builder("walker", "walk", 4)(0)
    step = env.reset()
    steps = 0
    while not step.last():
        step = env.step(np.zeros(env.action_spec().shape))
        steps += 1
    assert steps == 250
    assert env.physics.data.time == pytest.approx(25.0, abs=1e-6)


def test_locomotion_tasks_fix_their_repeat_for_every_path():
    assert get_task("cheetah_run").action_repeat == 4
    assert get_task("walker_walk").action_repeat == 2
    # The single and the batched env are the same repeated task.
    single = make_env("cheetah_run", seed=2).rollout(3)
    batched = make_env("cheetah_run", seed=2, num_envs=1)
    td = batched.reset()
    rewards = []
    for t in range(3):
        td.set(keys.ACTION, single[t][keys.ACTION].unsqueeze(0))
        td = batched.step(td)
        rewards.append(td["next", keys.REWARD].item())
        td = td["next"]
    np.testing.assert_allclose(rewards, single["next", keys.REWARD].squeeze(-1).numpy(), rtol=1e-5)


def test_bad_repeat_is_refused():
    with pytest.raises(ValueError, match="action repeat must be at least 1"):
        repeated_suite_builder("cheetah", "run", 0)
    with pytest.raises(ValueError, match="action repeat must be at least 1"):
        RepeatedActionTask(None, 0, 1)
