"""``point_mass_obstacle``: the task, its coin-flipping expert, and why averaging fails."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_il import keys
from torchrl_il.collectors import collect_demonstrations
from torchrl_il.envs import TaskSpec, make_env, obstacle_outcome
from torchrl_il.envs.point_mass_obstacle import (
    EPISODE_STEPS,
    GOAL,
    MASS_RADIUS,
    OBSTACLE_RADIUS,
    POSITION,
    START_X,
    START_X_SPREAD,
    TO_GOAL,
    VELOCITY,
    build_point_mass_obstacle,
)
from torchrl_il.evaluation import evaluate
from torchrl_il.evaluation.evaluate import rollout
from torchrl_il.experts import EXPERT_STATE, make_expert
from torchrl_il.experts.scripted import PointMassObstacleExpert

TASK = "point_mass_obstacle"
EPISODES = 120


def _spec():
    return make_env(TASK).action_spec


def _run(policy, episodes, seed=0):
    env = make_env(TASK, seed=seed, num_envs=episodes)
    primer = getattr(policy, "make_primer", lambda: None)()
    if primer is not None:
        env = env.append_transform(primer)
    data = rollout(env, policy, max_steps=EPISODE_STEPS)
    env.close()
    return data


@pytest.fixture(scope="module")
def expert_episodes():
    """``EPISODES`` expert episodes on task seeds 0.., run side by side."""
    expert = make_expert(TASK, action_spec=_spec(), action_key=keys.ACTION, seed=0)
    data = _run(expert, EPISODES)
    return data, obstacle_outcome(data.get((keys.NEXT, keys.OBSERVATION)))


def test_env_builds_with_flat_float32_observation():
    env = make_env(TASK, seed=0)
    td = env.rollout(EPISODE_STEPS + 10)
    obs = td.get(keys.OBSERVATION)
    assert obs.dtype == torch.float32 and obs.shape == (EPISODE_STEPS, 6)
    # Fixed length: the episode ends at the time limit, truncated, never terminated.
    done = td.get((keys.NEXT, keys.DONE)).squeeze(-1)
    assert done.nonzero().squeeze(-1).tolist() == [EPISODE_STEPS - 1]
    assert not td.get((keys.NEXT, keys.TERMINATED)).any()
    torch.testing.assert_close(obs[:, TO_GOAL], torch.tensor(GOAL) - obs[:, POSITION])
    start = obs[0]
    assert START_X - START_X_SPREAD - 0.01 < start[0] < START_X + START_X_SPREAD + 0.01 and start[1].abs() < 0.005
    assert (start[VELOCITY] == 0).all()


def test_single_and_batched_paths_agree():
    batched = make_env(TASK, seed=5, num_envs=3).reset().get(keys.OBSERVATION)
    single = make_env(TASK, seed=7).reset().get(keys.OBSERVATION)
    torch.testing.assert_close(batched[2], single)


def test_expert_succeeds(expert_episodes):
    _, outcome = expert_episodes
    assert outcome["success"][:40].float().mean() >= 0.95
    assert outcome["success"].float().mean() >= 0.98
    assert (outcome["side"] != 0).all()


def test_sides_are_balanced(expert_episodes):
    _, outcome = expert_episodes
    left = (outcome["side"] == 1).float()
    assert 0.3 <= left[:40].mean() <= 0.7
    assert 0.35 <= left.mean() <= 0.65


def _cross_validated_accuracy(features, labels, folds=5):
    """Accuracy of a logistic regression (standardized features), ``folds``-fold."""
    n = features.shape[0]
    correct = 0
    for fold in range(folds):
        test = torch.arange(n) % folds == fold
        train_x, train_y = features[~test], labels[~test]
        mean, std = train_x.mean(0), train_x.std(0).clamp_min(1e-12)
        standardize = lambda x: (x - mean) / std  # noqa: E731
        weight = torch.zeros(features.shape[1], dtype=features.dtype, requires_grad=True)
        bias = torch.zeros((), dtype=features.dtype, requires_grad=True)
        optimizer = torch.optim.LBFGS([weight, bias], max_iter=100)

        def closure():
            optimizer.zero_grad()
            logits = standardize(train_x) @ weight + bias
            loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, train_y)
            loss = loss + 1e-3 * weight.square().sum()
            loss.backward()
            return loss

        optimizer.step(closure)
        with torch.no_grad():
            predicted = (standardize(features[test]) @ weight + bias) > 0
        correct += (predicted == labels[test].bool()).sum().item()
    return correct / n


def test_side_is_not_predictable_from_the_start(expert_episodes):
    data, outcome = expert_episodes
    start = data.get(keys.OBSERVATION)[:, 0].double()
    start = start[:, [0, 1]]  # the velocity is zero and to_goal repeats the position
    side = (outcome["side"] == 1).double()
    assert abs(_cross_validated_accuracy(start, side) - 0.5) <= 0.15
    # The same classifier does find a side that the start does decide.
    leaked = (start[:, 1] > 0).double()
    assert _cross_validated_accuracy(start, leaked) >= 0.9


def _random_states(n, generator, *, y_low, y_high):
    x = torch.empty(n).uniform_(-0.28, 0.05, generator=generator)
    y = torch.empty(n).uniform_(y_low, y_high, generator=generator)
    y = y * torch.where(torch.rand(n, generator=generator) < 0.5, 1.0, -1.0)
    velocity = torch.empty(n, 2).uniform_(-0.2, 0.2, generator=generator)
    position = torch.stack([x, y], -1)
    return torch.cat([position, torch.tensor(GOAL) - position, velocity], -1)


def test_expert_commits_to_the_side_it_is_on():
    expert = PointMassObstacleExpert(_spec(), seed=1)
    generator = torch.Generator().manual_seed(0)
    obs = _random_states(4000, generator, y_low=expert.zone, y_high=0.28)
    y = obs[:, 1:2]
    held = torch.randint(-1, 2, (4000, 1), generator=generator).float()
    action, state = expert.act(obs, {"side": held})
    # Off the axis the side is sign(y), whatever coin was held.
    torch.testing.assert_close(state["side"], torch.sign(y))
    # Short of the passing distance and not already moving outwards, the lateral
    # command points to that side.
    inward = (y.abs() < expert.pass_y) & (obs[:, 5:6] * torch.sign(y) <= 0) & (obs[:, :1] <= expert.pass_x)
    assert inward.sum() > 500
    assert (torch.sign(action[:, 1:2])[inward] == torch.sign(y)[inward]).all()


def test_coin_only_in_the_zone_and_held():
    expert = PointMassObstacleExpert(_spec(), seed=2)
    generator = torch.Generator().manual_seed(1)
    obs = _random_states(2000, generator, y_low=0.0, y_high=expert.zone * 0.99)
    fresh = expert.act(obs, {"side": torch.zeros(2000, 1)})[1]["side"]
    assert set(fresh.unique().tolist()) == {-1.0, 1.0}
    assert 0.4 < (fresh == 1).float().mean() < 0.6
    # Once drawn, the coin is kept inside the zone.
    for _ in range(3):
        torch.testing.assert_close(expert.act(obs, {"side": fresh})[1]["side"], fresh)


def test_coin_is_redrawn_at_each_episode_start():
    expert = make_expert(TASK, action_spec=_spec(), seed=3)
    obs = make_env(TASK, seed=0, num_envs=4).reset().get(keys.OBSERVATION).repeat(16, 1)
    held = torch.ones(64, 1)
    td = TensorDict(
        {keys.OBSERVATION: obs, keys.IS_INIT: torch.ones(64, 1, dtype=torch.bool),
         EXPERT_STATE: {"side": held}},
        [64],
    )
    side = expert(td).get((keys.NEXT, EXPERT_STATE, "side"))
    assert (side == -1).any() and (side == 1).any()
    td.set(keys.IS_INIT, torch.zeros(64, 1, dtype=torch.bool))
    assert (expert(td).get((keys.NEXT, EXPERT_STATE, "side")) == 1).all()


def test_seeded_expert_is_reproducible():
    def sides(seed):
        data = _run(make_expert(TASK, action_spec=_spec(), action_key=keys.ACTION, seed=seed), 16)
        return obstacle_outcome(data.get((keys.NEXT, keys.OBSERVATION)))["side"]

    a, b = sides(4), sides(4)
    assert torch.equal(a, b)


def test_expert_in_the_collector_draws_a_coin_per_episode():
    expert = make_expert(TASK, action_spec=_spec(), seed=5)
    demos = collect_demonstrations(TASK, expert, 6, num_envs=2)
    episode = demos.data.get(keys.EPISODE)
    obs = demos.data.get((keys.NEXT, keys.OBSERVATION))
    episodes = torch.stack([obs[episode == i] for i in range(6)])
    outcome = obstacle_outcome(episodes)
    assert outcome["success"].all()
    assert set(outcome["side"].tolist()) == {-1, 1}


class _StraightAhead(TensorDictModule):
    """Full forward, no lateral command: what the average of the two sides asks at the start."""

    def __init__(self):
        super().__init__(
            lambda obs: torch.stack([torch.ones_like(obs[..., 0]), torch.zeros_like(obs[..., 0])], -1),
            in_keys=[keys.OBSERVATION],
            out_keys=[keys.ACTION],
        )


class _ModeAverage(TensorDictModule):
    """The mean of the expert's left and right actions at every state."""

    def __init__(self, expert):
        def act(obs):
            ones = torch.ones(*obs.shape[:-1], 1)
            left = expert.act(obs, {"side": ones})[0]
            right = expert.act(obs, {"side": -ones})[0]
            return (left + right) / 2

        super().__init__(act, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION])


def test_straight_ahead_touches_the_obstacle():
    data = _run(_StraightAhead(), 40)
    outcome = obstacle_outcome(data.get((keys.NEXT, keys.OBSERVATION)))
    assert outcome["touched"].all()
    assert (outcome["side"] == 0).all()
    assert not outcome["success"].any()
    # Touching zeroes the reward.
    position = data.get((keys.NEXT, keys.OBSERVATION))[..., POSITION]
    touching = position.norm(dim=-1) < OBSTACLE_RADIUS + MASS_RADIUS
    assert (data.get((keys.NEXT, keys.REWARD)).squeeze(-1)[touching] == 0).all()


def test_averaging_the_two_sides_never_succeeds():
    expert = PointMassObstacleExpert(_spec())
    data = _run(_ModeAverage(expert), 40)
    outcome = obstacle_outcome(data.get((keys.NEXT, keys.OBSERVATION)))
    assert not outcome["success"].any()


class _Hesitant(TensorDictModule):
    """The expert, with no lateral command for its first ``steps`` steps."""

    def __init__(self, expert, steps):
        def act(obs, step_count, side):
            action, next_side = expert.act(obs, {"side": side})
            lateral = torch.where(step_count < steps, torch.zeros_like(action[..., 1:]), action[..., 1:])
            return torch.cat([action[..., :1], lateral], -1), next_side["side"]

        super().__init__(act, in_keys=[keys.OBSERVATION, keys.STEP_COUNT, (EXPERT_STATE, "side")],
                         out_keys=[keys.ACTION, (keys.NEXT, EXPERT_STATE, "side")])


@pytest.mark.parametrize(("steps", "at_least", "at_most"), [(0, 1.0, 1.0), (6, 0.0, 0.0)])
def test_hesitating_before_steering_touches_the_obstacle(steps, at_least, at_most):
    expert = PointMassObstacleExpert(_spec(), seed=0)
    env = make_env(TASK, seed=0, num_envs=40)
    env = env.append_transform(expert.make_primer())
    data = rollout(env, _Hesitant(expert, steps), max_steps=EPISODE_STEPS)
    success = obstacle_outcome(data.get((keys.NEXT, keys.OBSERVATION)))["success"].float().mean()
    assert at_least <= success.item() <= at_most


def test_evaluate_reports_success_from_observations():
    spec = _spec()
    expert = make_expert(TASK, action_spec=spec, action_key=keys.ACTION)
    # Episodes of 250 steps in a 1000-step rollout: later episodes must not count.
    assert evaluate(expert, TASK, episodes=8, max_steps=1000).success_rate == 1.0
    assert evaluate(_StraightAhead(), TASK, episodes=8, max_steps=1000).success_rate == 0.0


def test_outcome_of_handmade_trajectories():
    x = torch.linspace(-0.22, 0.22, 60)
    arc = 0.12 * torch.cos(x / 0.22 * torch.pi / 2)
    rest = torch.zeros(60, 4)
    left = torch.cat([torch.stack([x, arc], -1), rest], -1)
    right = torch.cat([torch.stack([x, -arc], -1), rest], -1)
    through = torch.cat([torch.stack([x, torch.zeros(60)], -1), rest], -1)
    short = left[:20]
    out = obstacle_outcome(torch.stack([left, right, through]))
    assert out["success"].tolist() == [True, True, False]
    assert out["side"].tolist() == [1, -1, 0]
    assert out["touched"].tolist() == [False, False, True]
    assert out["reached"].tolist() == [True, True, True]
    short_out = obstacle_outcome(short)
    assert short_out["side"].item() == 0 and not short_out["reached"] and short_out["side"].shape == ()


def test_outcome_refuses_wrong_shapes():
    with pytest.raises(ValueError, match=r"observations must be \[\.\.\., T, 6\], got shape \(10, 4\)"):
        obstacle_outcome(torch.zeros(10, 4))


def test_task_spec_refuses_unknown_success_input():
    with pytest.raises(ValueError, match="success_from must be 'rewards' or 'observations', got 'actions'"):
        TaskSpec("obstacle_test", build_point_mass_obstacle, PointMassObstacleExpert, success_from="actions")
