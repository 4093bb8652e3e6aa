"""collect_rollouts on a task name, an environment or a factory; DAgger's mixture built once per learner."""

import functools

import pytest
import torch

from torchrl_il import keys
from torchrl_il.collectors import BetaMixtureRollouts, LinearBeta, RoundContext, collect_rollouts
from torchrl_il.envs import make_env
from torchrl_il.experts import make_expert
from torchrl_il.policies import make_policy

TASK = "cartpole_swingup"


def _expert(action_key=keys.EXPERT_ACTION):
    return make_expert(TASK, action_spec=make_env(TASK).action_spec, action_key=action_key)


def test_an_env_or_a_factory_collects_what_the_task_name_collects():
    expert = _expert(keys.ACTION)
    by_name = collect_rollouts(TASK, expert, 3, episode_steps=20, seed=5, num_envs=2)
    factory = functools.partial(make_env, TASK, seed=5, num_envs=2, max_episode_steps=20)
    for source in (factory, factory()):
        data = collect_rollouts(source, expert, 3, episode_steps=20)
        assert (data == by_name).all()


def test_an_env_instance_with_workers_and_a_factory_list_without_are_refused():
    expert = _expert(keys.ACTION)
    with pytest.raises(ValueError, match="needs a task name or env factories"):
        collect_rollouts(make_env(TASK, num_envs=1), expert, 1, workers=2)
    with pytest.raises(ValueError, match="needs workers > 0"):
        collect_rollouts([functools.partial(make_env, TASK, num_envs=1)], expert, 1)


def test_the_beta_mixture_is_built_once_per_learner_and_follows_the_schedule():
    env = make_env(TASK)
    learner = make_policy("gaussian", env.observation_spec[keys.OBSERVATION], env.action_spec)
    strategy = BetaMixtureRollouts(LinearBeta(beta0=1.0, rounds_to_zero=2))

    def context(index, policy):
        return RoundContext(index=index, seed=100 + 10 * index, task=TASK, expert=_expert(), learner=policy,
                            action_spec=env.action_spec, labels=40, episode_steps=20, episodes=2, num_envs=2)

    first = strategy.collect(context(0, learner))
    mixture = strategy._mixture
    second = strategy.collect(context(1, learner))
    assert strategy._mixture is mixture and mixture.beta == 0.5
    assert first.info["beta"] == 1.0 and second.info["beta"] == 0.5
    assert first.transitions.get(keys.SOURCE).unique().tolist() == [0]
    assert second.transitions.get(keys.SOURCE).unique().tolist() == [1]
    # A fresh mixture for the same round draws the same coins.
    fresh = BetaMixtureRollouts(LinearBeta(beta0=1.0, rounds_to_zero=2)).collect(context(1, learner))
    assert torch.equal(fresh.transitions.get(keys.EXPERT_ACTED), second.transitions.get(keys.EXPERT_ACTED))
    other = make_policy("gaussian", env.observation_spec[keys.OBSERVATION], env.action_spec)
    strategy.collect(context(2, other))
    assert strategy._mixture is not mixture and strategy._mixture.learner is other
