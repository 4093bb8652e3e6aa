"""Expert demonstrations: whole episodes, ordered by seed, from a task name, an env or a factory."""

import functools

import pytest
import torch

from torchrl_il import keys
from torchrl_il.collectors import collect_demonstrations
from torchrl_il.envs import make_env
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import make_expert

TASK = "point_mass_easy"


@pytest.fixture(scope="module")
def demos():
    expert = make_expert(TASK, action_spec=make_env(TASK).action_spec)
    return collect_demonstrations(TASK, expert, 5, seed=40, num_envs=2)


def test_collection_has_whole_labelled_episodes(demos):
    data = demos.data
    assert demos.num_episodes == 5
    assert len(demos) == 5 * 1000
    assert data.get(keys.EPISODE).unique().tolist() == [0, 1, 2, 3, 4]
    # The expert acted: the executed action is its label.
    torch.testing.assert_close(data.get(keys.ACTION), data.get(keys.EXPERT_ACTION))
    for e in range(5):
        ep = data[data.get(keys.EPISODE) == e]
        steps = ep.get((keys.NEXT, keys.STEP_COUNT)).squeeze(-1)
        assert steps.tolist() == list(range(1, 1001))
        assert ep.get(keys.IS_INIT)[0].item() and not ep.get(keys.IS_INIT)[1:].any()
        assert ep.get((keys.NEXT, keys.DONE))[-1].item()


def test_collection_returns_match_evaluation(demos):
    """Episodes are the first episodes of envs seeded seed + i (num_envs=2 here: 0,1 then 2,3, 4)."""
    spec = make_env(TASK).action_spec
    res = evaluate(make_expert(TASK, action_spec=spec, action_key=keys.ACTION), TASK, episodes=2, seed=40)
    assert demos.metadata["returns"][:2] == pytest.approx(res.returns)
    assert demos.metadata["return_mean"] == pytest.approx(sum(demos.metadata["returns"]) / 5)


def test_an_env_or_a_factory_gives_what_the_task_name_gives():
    expert = make_expert("cartpole_swingup", action_spec=make_env("cartpole_swingup").action_spec)
    by_name = collect_demonstrations("cartpole_swingup", expert, 2, seed=7, num_envs=2)
    factory = functools.partial(make_env, "cartpole_swingup", seed=7, num_envs=2)
    env = factory()
    for source in (env, factory):
        dataset = collect_demonstrations(source, expert, 2, task="cartpole_swingup", seed=7)
        assert dataset.metadata == by_name.metadata
        assert (dataset.data == by_name.data).all()
    # An env passed in is left open: it still steps.
    assert env.rollout(2).shape == torch.Size([2, 2])
    env.close()


def test_short_episodes_from_a_given_env_match_the_task_name():
    expert = make_expert("cartpole_swingup", action_spec=make_env("cartpole_swingup").action_spec)
    env = make_env("cartpole_swingup", seed=3, num_envs=2, max_episode_steps=25)
    given = collect_demonstrations(env, expert, 2, task="cartpole_swingup", max_steps=25).data
    reference = make_env("cartpole_swingup", seed=3, num_envs=2, max_episode_steps=25)
    expected = collect_demonstrations(reference, expert, 2, task="cartpole_swingup", max_steps=25).data
    assert given.shape == torch.Size([50])
    torch.testing.assert_close(given.get(keys.OBSERVATION), expected.get(keys.OBSERVATION), rtol=0, atol=0)


def test_an_env_needs_the_task_name():
    expert = make_expert(TASK, action_spec=make_env(TASK).action_spec)
    with pytest.raises(ValueError, match="needs task="):
        collect_demonstrations(make_env(TASK, num_envs=1), expert, 1)


def test_bad_episode_count():
    expert = make_expert(TASK, action_spec=make_env(TASK).action_spec)
    with pytest.raises(ValueError, match="num_episodes must be at least 1, got -1"):
        collect_demonstrations(TASK, expert, -1)
