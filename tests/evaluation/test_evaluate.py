import pytest
import torch

from torchrl_il import keys
from torchrl_il.envs import make_env
from torchrl_il.evaluation import disagreement, evaluate, normalized_return
from torchrl_il.experts import make_expert
from torchrl_il.policies import UniformRandomPolicy


def test_disagreement_is_max_norm_over_range():
    low, high = torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 10.0])
    expert = torch.zeros(4, 2)
    learner = torch.tensor([[0.19, 0.0], [0.21, 0.0], [0.0, 0.9], [0.0, 1.1]])
    # range 2 -> 0.1 tolerance is 0.2 in dim 0; range 10 -> 1.0 in dim 1
    assert disagreement(learner, expert, low, high, 0.1).tolist() == [0.0, 1.0, 0.0, 1.0]


def test_normalized_return():
    assert normalized_return(60.0, 110.0, 10.0) == pytest.approx(0.5)


def test_expert_never_disagrees_with_itself_and_random_does():
    task = "reacher_easy"
    spec = make_env(task).action_spec
    expert = make_expert(task, action_spec=spec)
    as_policy = make_expert(task, action_spec=spec, action_key=keys.ACTION)
    res = evaluate(as_policy, task, episodes=2, expert=expert, max_steps=200)
    assert res.disagreement_rate == 0.0
    assert len(res.cost_per_step) == 200
    rnd = evaluate(UniformRandomPolicy(spec, seed=0), task, episodes=2, expert=expert, max_steps=200)
    assert rnd.disagreement_rate > 0.5
    assert res.success_rate is not None


def test_evaluation_is_reproducible_and_seeded():
    task = "pendulum_swingup"
    spec = make_env(task).action_spec
    expert = make_expert(task, action_spec=spec, action_key=keys.ACTION)
    a = evaluate(expert, task, episodes=3, seed=5, max_steps=100)
    b = evaluate(expert, task, episodes=3, seed=5, max_steps=100)
    c = evaluate(expert, task, episodes=3, seed=6, max_steps=100)
    assert a.returns == b.returns
    # Episodes i of seed 5 are episodes i-1 of seed 6 (same task seeds).
    assert a.returns[1:] == c.returns[:2]
    assert a.success_rate is None
    assert a.return_std == pytest.approx(torch.tensor(a.returns).std(unbiased=False).item(), rel=1e-5)


def test_bad_episode_count():
    spec = make_env("cartpole_balance").action_spec
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        evaluate(UniformRandomPolicy(spec), "cartpole_balance", episodes=0)


def _compose(*overrides: str):
    from hydra import compose, initialize

    from torchrl_il.config import register_configs

    register_configs()
    with initialize(version_base=None, config_path="../../conf"):
        return compose(config_name="config", overrides=list(overrides))


@pytest.mark.parametrize("overrides,interaction", [
    (("policy=gaussian",), "deterministic"),
    (("policy=gaussian",), "random"),
    (("policy=deterministic",), "deterministic"),
    (("policy=mog",), "deterministic"),
    (("policy=gaussian", "backbone=lstm"), "deterministic"),
    (("policy=gaussian", "backbone=history"), "random"),
])
def test_evaluation_on_the_collection_path_equals_env_rollout(overrides, interaction):
    # The evaluation steps through TorchRL's Collector with the learner's plain mode
    # function; it must visit the states, and record the actions, that TorchRL's
    # env.rollout of the policy followed by the expert does.
    from tensordict.nn import TensorDictSequential

    from torchrl_il.evaluation import labelled_rollout, rollout
    from torchrl_il.objectives import build_learner

    task = "cartpole_swingup"
    env = make_env(task)
    policy, _ = build_learner(_compose(f"env={task}", *overrides), env.observation_spec[keys.OBSERVATION],
                              env.action_spec)
    expert = make_expert(task, action_spec=env.action_spec)
    torch.manual_seed(0)
    data, _ = labelled_rollout(policy, task, episodes=3, seed=4, expert=expert, max_steps=80, interaction=interaction)
    torch.manual_seed(0)
    batch = make_env(task, seed=4, num_envs=3)
    for module in (policy, expert):
        primer = getattr(module, "make_primer", lambda: None)()
        for transform in primer if isinstance(primer, (list, tuple)) else [primer]:
            if transform is not None:
                batch = batch.append_transform(transform)
    reference = rollout(batch, TensorDictSequential(policy, expert), max_steps=80, interaction=interaction)
    for key in (keys.OBSERVATION, keys.ACTION, keys.EXPERT_ACTION, (keys.NEXT, keys.REWARD), (keys.NEXT, keys.DONE)):
        assert torch.equal(data.get(key), reference.get(key)), key


@pytest.mark.parametrize("with_expert", [False, True])
def test_a_generator_policy_draws_as_in_env_rollout(with_expert):
    # The collector must not run the policy before the first step: a uniform random
    # policy (or a noisy expert) would draw from its generator, and the random
    # reference would change.
    from tensordict.nn import TensorDictSequential

    from torchrl_il.evaluation import labelled_rollout, rollout

    task = "reacher_easy"
    spec = make_env(task).action_spec

    def modules():
        expert = make_expert(task, "noisy", action_spec=spec, seed=3) if with_expert else None
        return UniformRandomPolicy(spec, seed=1), expert

    policy, expert = modules()
    data, _ = labelled_rollout(policy, task, episodes=2, expert=expert, max_steps=40)
    reference = rollout(make_env(task, num_envs=2), TensorDictSequential(*[m for m in modules() if m is not None]),
                        max_steps=40)
    for key in (keys.ACTION, (keys.NEXT, keys.OBSERVATION)) + ((keys.EXPERT_ACTION,) if with_expert else ()):
        assert torch.equal(data.get(key), reference.get(key)), key


def test_two_evaluations_of_a_diffusion_policy_are_the_same():
    """Its held noise restarts from the evaluation seed: the same weights on the same seeds, the same returns."""
    from torchrl_il.evaluation import labelled_rollout
    from torchrl_il.policies import make_policy, reseed

    task = "point_mass_obstacle"
    env = make_env(task)
    torch.manual_seed(0)
    policy = make_policy("diffusion", env.observation_spec[keys.OBSERVATION], env.action_spec, num_cells=[16],
                         ddim_steps=2)
    first = evaluate(policy, task, episodes=3, seed=2, max_steps=60)
    # The generator went on drawing for those episodes; the next evaluation restarts it.
    second = evaluate(policy, task, episodes=3, seed=2, max_steps=60)
    assert second.returns == first.returns
    chunked = make_policy("diffusion", env.observation_spec[keys.OBSERVATION], env.action_spec, num_cells=[16],
                          ddim_steps=2, chunk=3)
    a, _ = labelled_rollout(chunked, task, episodes=2, seed=2, max_steps=20)
    b, _ = labelled_rollout(chunked, task, episodes=2, seed=2, max_steps=20)
    assert torch.equal(a.get(keys.ACTION), b.get(keys.ACTION))
    # And the noise matters: the same episodes from another noise act otherwise.
    from torchrl_il.evaluation.evaluate import LabelledPolicy, _side_by_side

    def episodes(seed):
        reseed(policy, seed)
        batch = make_env(task, seed=2, num_envs=3).append_transform(policy.make_primer())
        return _side_by_side(batch, LabelledPolicy(policy), 60).get(keys.ACTION)

    assert torch.equal(episodes(2), labelled_rollout(policy, task, episodes=3, seed=2, max_steps=60)[0][keys.ACTION])
    assert not torch.equal(episodes(7), episodes(2))
