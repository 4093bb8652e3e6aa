"""``point_mass_cue``: the cue, the gated start, the remembering expert, and why memory is needed."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import step_mdp

from torchrl_il import keys
from torchrl_il.envs import get_task, make_env
from torchrl_il.envs.point_mass_cue import (
    CUE,
    CUE_STEPS,
    EPISODE_STEPS,
    GOAL_DISTANCE,
    GOAL_RADIUS,
    POSITION,
    SUCCESS_WINDOW,
    VELOCITY,
    build_point_mass_cue,
    cue_outcome,
    cue_success,
)
from torchrl_il.evaluation import evaluate
from torchrl_il.evaluation.evaluate import rollout
from torchrl_il.experts import EXPERT_STATE, make_expert
from torchrl_il.experts.scripted import PointMassCueExpert

TASK = "point_mass_cue"


def _spec():
    return make_env(TASK).action_spec


class _Constant(TensorDictModule):
    """The same action at every step of every environment."""

    def __init__(self, action):
        action = torch.as_tensor(action, dtype=torch.float32)
        super().__init__(
            lambda obs: action.expand(*obs.shape[:-1], 2).clone(),
            in_keys=[keys.OBSERVATION],
            out_keys=[keys.ACTION],
        )


class _Sequence(TensorDictModule):
    """Action ``sequence[t]`` at step ``t`` of the episode, the same in every environment."""

    def __init__(self, sequence):
        def act(obs, step_count):
            return sequence[step_count.squeeze(-1).clamp_max(len(sequence) - 1)]

        super().__init__(act, in_keys=[keys.OBSERVATION, keys.STEP_COUNT], out_keys=[keys.ACTION])


def _run(policy, episodes, seed=0, max_steps=EPISODE_STEPS):
    env = make_env(TASK, seed=seed, num_envs=episodes)
    primer = getattr(policy, "make_primer", lambda: None)()
    if primer is not None:
        env = env.append_transform(primer)
    data = rollout(env, policy, max_steps=max_steps)
    env.close()
    return data


def _all_observations(data):
    """``[episodes, T + 1, 6]``: the observation at the reset, then after each step."""
    return torch.cat([data.get(keys.OBSERVATION)[:, :1], data.get((keys.NEXT, keys.OBSERVATION))], 1)


def _goals(data):
    """``[episodes]``: the cued goal of each episode, ``+1`` / ``-1``."""
    return data.get(keys.OBSERVATION)[:, 0, CUE][:, 0]


@pytest.fixture(scope="module")
def expert_episodes():
    """Expert episodes on task seeds 0-9, the expert acting."""
    expert = make_expert(TASK, action_spec=_spec(), action_key=keys.ACTION)
    return _run(expert, 10)


def test_env_builds_with_flat_float32_observation():
    env = make_env(TASK, seed=0)
    td = env.rollout(EPISODE_STEPS + 10)
    obs = td.get(keys.OBSERVATION)
    assert obs.dtype == torch.float32 and obs.shape == (EPISODE_STEPS, 6)
    # Fixed length: the episode ends at the time limit, truncated, never terminated.
    done = td.get((keys.NEXT, keys.DONE)).squeeze(-1)
    assert done.nonzero().squeeze(-1).tolist() == [EPISODE_STEPS - 1]
    assert not td.get((keys.NEXT, keys.TERMINATED)).any()
    # Every episode starts at rest, exactly at the origin.
    assert (obs[0, POSITION] == 0).all() and (obs[0, VELOCITY] == 0).all()


def test_single_and_batched_paths_agree():
    policy = _Constant([0.3, -0.2])
    batched = _run(policy, 3, seed=5, max_steps=40).get((keys.NEXT, keys.OBSERVATION))
    single = make_env(TASK, seed=7).rollout(40, policy).get((keys.NEXT, keys.OBSERVATION))
    torch.testing.assert_close(batched[2], single)


def test_cue_is_shown_for_exactly_cue_steps_observations():
    data = _run(_Constant([0.5, 0.5]), 10, max_steps=60)
    cue = _all_observations(data)[..., CUE]
    goals = _goals(data)
    assert set(goals.tolist()) == {-1.0, 1.0}
    expected = torch.stack([goals, torch.zeros_like(goals)], -1)
    assert (cue[:, :CUE_STEPS] == expected[:, None]).all()
    assert (cue[:, CUE_STEPS:] == 0).all()


@pytest.mark.parametrize("action", [[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
def test_body_does_not_move_during_the_cue(action):
    data = _run(_Constant(action), 6, max_steps=CUE_STEPS + 3)
    obs = _all_observations(data)
    # The actuators are off until the cue is gone, whatever the action ...
    assert (obs[:, : CUE_STEPS + 1, POSITION] == 0).all()
    assert (obs[:, : CUE_STEPS + 1, VELOCITY] == 0).all()
    # ... and on from the release: the action at the release observation moves the mass.
    moved = obs[:, CUE_STEPS + 1, VELOCITY]
    assert (torch.sign(moved) == torch.tensor(action)).all()


def test_release_state_is_the_same_for_both_goals():
    generator = torch.Generator().manual_seed(0)
    sequence = torch.rand(CUE_STEPS + 30, 2, generator=generator) * 2 - 1
    data = _run(_Sequence(sequence), 12, max_steps=CUE_STEPS + 30)
    goals = _goals(data)
    assert set(goals.tolist()) == {-1.0, 1.0}
    obs = _all_observations(data)
    release = obs[:, CUE_STEPS]
    assert (release == 0).all()
    # Under the same actions, every episode has the same physical trajectory, to the bit:
    # after the cue nothing tells the goals apart.
    physical = obs[..., POSITION.start:VELOCITY.stop]
    assert physical.shape[-1] == 4
    assert (physical == physical[:1]).all()
    assert (physical[0, -1] != 0).all()  # and the actions did move the mass


def test_both_goals_occur_over_seeds_and_episodes():
    first = torch.stack([make_env(TASK, seed=s).reset().get(keys.OBSERVATION)[CUE.start] for s in range(10)])
    assert set(first.tolist()) == {-1.0, 1.0}
    # Consecutive episodes of one environment draw their goals anew.
    env = make_env(TASK, seed=0, num_envs=1)
    goals = [env.reset().get(keys.OBSERVATION)[0, CUE.start].item() for _ in range(20)]
    assert set(goals) == {-1.0, 1.0}


def test_reward_is_one_in_the_cued_target_and_zero_in_the_other():
    data = _run(_Constant([0.0, 0.0]), 2, max_steps=2)
    env = build_point_mass_cue(0)
    task, physics = env.task, env.physics
    env.reset()
    physics.named.data.qpos[:] = task.goal
    assert task.get_reward(physics) == 1.0
    physics.named.data.qpos[:] = -task.goal
    assert task.get_reward(physics) < 1e-12
    physics.named.data.qpos[:] = 0.0
    assert task.get_reward(physics) < 1e-12
    assert (data.get((keys.NEXT, keys.REWARD)) < 1e-12).all()


def test_expert_succeeds_at_the_cued_goal():
    expert = make_expert(TASK, action_spec=_spec(), action_key=keys.ACTION)
    # A 1000-step rollout holds later episodes: only the first counts.
    result = evaluate(expert, TASK, episodes=10, seed=0, max_steps=1000)
    assert result.success_rate == 1.0
    assert result.return_mean >= 120, result.returns
    assert result.outcomes["side"] == result.outcomes["cued"]
    assert set(result.outcomes["side"]) == {-1, 1}


def test_expert_actions_are_smooth_and_inside_the_bounds(expert_episodes):
    action = expert_episodes.get(keys.ACTION)
    assert action.abs().max() < 0.9
    # A PD law: no jumps between steps after the release.
    assert (action[:, CUE_STEPS + 1:] - action[:, CUE_STEPS:-1]).abs().max() < 0.1
    # It settles in the goal it was shown, well before the success window.
    obs = expert_episodes.get((keys.NEXT, keys.OBSERVATION))
    goal = torch.stack([_goals(expert_episodes) * GOAL_DISTANCE, torch.zeros(10)], -1)
    distance = (obs[..., POSITION] - goal[:, None]).norm(dim=-1)
    assert (distance[:, -SUCCESS_WINDOW:] < GOAL_RADIUS).all()


def test_expert_remembers_the_cue_and_is_idle_without_one():
    expert = PointMassCueExpert(_spec())
    generator = torch.Generator().manual_seed(0)
    obs = torch.randn(500, 6, generator=generator) * 0.1
    obs[:, CUE] = 0.0
    held = torch.where(torch.rand(500, 1, generator=generator) < 0.5, 1.0, -1.0) * torch.tensor([1.0, 0.0])
    action, state = expert.act(obs, {"goal": held})
    torch.testing.assert_close(state["goal"], held)
    # Towards the held goal from between the targets, at rest.
    at_rest = obs.clone()
    at_rest[:, VELOCITY] = 0.0
    at_rest[:, POSITION] = 0.0
    assert (torch.sign(expert.act(at_rest, {"goal": held})[0][:, 0]) == held[:, 0]).all()
    # A shown cue replaces the memory.
    shown = obs.clone()
    shown[:, CUE] = -held
    assert torch.equal(expert.act(shown, {"goal": held})[1]["goal"], -held)
    # With no cue seen, no action.
    action, state = expert.act(obs, {"goal": torch.zeros(500, 2)})
    assert (action == 0).all() and (state["goal"] == 0).all()


def test_memory_is_cleared_at_is_init():
    expert = make_expert(TASK, action_spec=_spec())
    obs = torch.zeros(4, 6)
    obs[:, POSITION] = 0.05
    td = TensorDict(
        {keys.OBSERVATION: obs, keys.IS_INIT: torch.tensor([[True], [False], [True], [False]]),
         EXPERT_STATE: {"goal": torch.tensor([[1.0, 0.0]] * 4)}},
        [4],
    )
    td = expert(td)
    assert td.get((keys.NEXT, EXPERT_STATE, "goal"))[:, 0].tolist() == [0.0, 1.0, 0.0, 1.0]
    action = td.get(keys.EXPERT_ACTION)
    assert (action[[0, 2]] == 0).all() and (action[[1, 3]] != 0).all()


def test_memory_resets_per_env_in_a_batch():
    """Two envs resetting at different times: each memory holds its own episode's cue."""
    env = make_env(TASK, num_envs=2, seed=0)
    expert = make_expert(TASK, action_spec=env.action_spec, action_key=keys.ACTION)
    env = env.append_transform(expert.make_primer())
    td = env.reset()
    first = td.get(keys.OBSERVATION)[:, CUE.start].clone()
    memories, cues = [], []
    reset_at = CUE_STEPS + 5
    for t in range(reset_at + CUE_STEPS + 5):
        td = expert(td)
        memories.append(td.get((keys.NEXT, EXPERT_STATE, "goal"))[:, 0].clone())
        td = step_mdp(env.step(td))
        if t == reset_at:  # env 0 starts new episodes until its goal changes
            for _ in range(20):
                td.set("_reset", torch.tensor([[True], [False]]))
                td = env.reset(td)
                if td.get(keys.OBSERVATION)[0, CUE.start] != first[0]:
                    break
            assert td.get(keys.IS_INIT).squeeze(-1).tolist() == [True, False]
        cues.append(td.get(keys.OBSERVATION)[:, CUE.start].clone())
    memories = torch.stack(memories)
    second = -first[0]
    assert (memories[: reset_at + 1, 0] == first[0]).all()
    assert (memories[reset_at + 1:, 0] == second).all()
    # env 1 never reset: it keeps its first cue long after the cue is gone.
    assert (memories[:, 1] == first[1]).all()
    assert (torch.stack(cues)[CUE_STEPS:reset_at, :] == 0).all()


class _Guess(TensorDictModule):
    """The expert's law to one fixed goal: a policy of the current observation alone."""

    def __init__(self, side):
        expert = PointMassCueExpert(_spec())

        def act(obs):
            goal = torch.tensor([float(side), 0.0]).expand(*obs.shape[:-1], 2)
            return expert.act(obs, {"goal": goal})[0]

        super().__init__(act, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION])


@pytest.mark.parametrize("side", [1, -1])
def test_a_markov_guess_succeeds_only_where_it_guessed_right(side):
    result = evaluate(_Guess(side), TASK, episodes=10, seed=0, max_steps=EPISODE_STEPS)
    cued = torch.tensor(result.outcomes["cued"])
    assert result.outcomes["side"] == [side] * 10
    assert result.success_rate == (cued == side).float().mean().item()
    assert 0 < result.success_rate < 1


def test_success_is_judged_on_the_episode():
    rewards = torch.zeros(3, 1000)
    rewards[0, EPISODE_STEPS - SUCCESS_WINDOW:EPISODE_STEPS] = 1.0  # settled, then zeros after the end
    rewards[1, : EPISODE_STEPS - SUCCESS_WINDOW] = 1.0  # left the goal before the window
    rewards[2, EPISODE_STEPS - SUCCESS_WINDOW:EPISODE_STEPS] = 0.7
    assert cue_success(rewards).tolist() == [True, False, False]
    assert cue_success(rewards[:, :EPISODE_STEPS]).tolist() == [True, False, False]
    assert get_task(TASK).success is cue_success


def test_outcome_of_handmade_trajectories():
    x = torch.linspace(0.0, GOAL_DISTANCE, 40)
    obs = torch.zeros(4, 40, 6)
    obs[:, :5, CUE.start] = torch.tensor([1.0, -1.0, 1.0, 0.0])[:, None]
    obs[0, :, POSITION.start] = x  # cued +x, ends there
    obs[1, :, POSITION.start] = x  # cued -x, ends at +x
    obs[2, :, POSITION.start] = x / 2  # ends between the targets
    obs[3, :, POSITION.start] = -x  # no cue seen, ends at -x
    out = cue_outcome(obs)
    assert out["side"].tolist() == [1, 1, 0, -1]
    assert out["cued"].tolist() == [1, -1, 1, 0]
    assert cue_outcome(obs[0])["side"].shape == ()


def test_outcome_refuses_wrong_shapes():
    with pytest.raises(ValueError, match=r"observations must be \[\.\.\., T, 6\], got shape \(10, 4\)"):
        cue_outcome(torch.zeros(10, 4))
