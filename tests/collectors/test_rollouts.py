"""collect_rollouts on a task name, an environment or a factory; DAgger's mixture built once per learner."""

import functools
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.collectors import (
    COLLECTORS,
    BetaMixtureRollouts,
    LinearBeta,
    MixturePolicy,
    RoundContext,
    collect_rollouts,
    environment_layout,
)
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


def test_the_environments_of_a_batch_do_not_depend_on_the_workers():
    assert environment_layout(32, 16, 2) == (16, 2, 8)
    assert environment_layout(5, 16, 2) == (5, 2, 3)  # the second worker steps one spare environment
    assert environment_layout(2, 16, 4) == (2, 2, 1)  # no worker without an environment
    assert environment_layout(40, 16, 1) == (16, 1, 16)
    with pytest.raises(ValueError, match="at least 1"):
        environment_layout(4, 16, 0)


def test_an_unknown_collector_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="unknown collector 'spark'; valid choices: multi_sync, distributed"):
        collect_rollouts(TASK, _expert(keys.ACTION), 1, workers=2, collector="spark")


def assert_same_transitions(a, b):
    """Equal structure and coins, exactly; equal values up to float rounding (a few ulps)."""
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        if x.is_floating_point():
            torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5, msg=lambda m: f"{key}: {m}")
        else:
            assert torch.equal(x, y), key


def _beta_mixture(beta=0.5):
    env = make_env(TASK)
    torch.manual_seed(0)
    learner = make_policy("gaussian", env.observation_spec[keys.OBSERVATION], env.action_spec, num_cells=[16])
    return MixturePolicy(_expert(), learner, action_spec=env.action_spec, beta=beta, expert_noise=0.1)


def test_each_environment_draws_from_its_own_generator():
    mixture = _beta_mixture()
    mixture.seed_environments(7, 0, 3)
    td = make_env(TASK, num_envs=3).reset()
    acted = torch.stack([mixture(td.clone()).get(keys.EXPERT_ACTED) for _ in range(40)])  # [step, env, 1]
    # Environment 1 alone, keyed on its global index, draws the same coins.
    mixture.seed_environments(7, 1, 1)
    alone = torch.stack([mixture(td[1:2].clone()).get(keys.EXPERT_ACTED) for _ in range(40)])
    assert torch.equal(alone[:, 0], acted[:, 1])
    assert not torch.equal(acted[:, 0], acted[:, 1])
    assert 0.25 < acted.float().mean().item() < 0.75
    with pytest.raises(ValueError, match="1 environment generators for a batch of 3"):
        mixture(td.clone())


_DISTRIBUTED = """
import sys

sys.path.insert(0, {tests!r})
from test_rollouts import TASK, _beta_mixture

from torchrl_il.collectors import collect_rollouts

if __name__ == "__main__":
    data = collect_rollouts(TASK, _beta_mixture(), 5, workers=2, collector="distributed", **{common!r})
    data.memmap({out!r})
"""


@pytest.mark.slow
def test_workers_and_collectors_collect_what_one_process_collects(tmp_path):
    """5 episodes on 3 environments (two back to back on two of them), beta 0.5 with DART's
    noise: one process, 2 MultiSyncCollector workers and 2 mp-launched DistributedCollector
    workers (one of them with a spare environment) give the same transitions: the same
    episodes, steps and coins exactly, the same values up to the rounding of the learner's
    matrix products, which BLAS picks by the number of rows (3 here, 2 in a worker).

    The distributed collection runs in a fresh interpreter, as a run starts it (its mp
    launcher spawns workers that pytest's captured file descriptors would follow)."""
    common = dict(episode_steps=30, seed=11, num_envs=3, generator_seed=4)
    alone = collect_rollouts(TASK, _beta_mixture(), 5, **common)
    assert alone.shape == (150,)
    assert 0.3 < alone.get(keys.EXPERT_ACTED).float().mean().item() < 0.7
    assert_same_transitions(collect_rollouts(TASK, _beta_mixture(), 5, workers=2, **common), alone)
    script, out = tmp_path / "distributed.py", tmp_path / "distributed"
    script.write_text(_DISTRIBUTED.format(tests=str(Path(__file__).parent), common=common, out=str(out)))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert_same_transitions(TensorDict.load_memmap(out), alone)
