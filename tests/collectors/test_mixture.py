"""The expert/learner mixture: who acts, what is recorded, and state across resets."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Unbounded

from torchrl_il import keys
from torchrl_il.collectors import (
    EnsembleGate,
    ExpertGate,
    MixturePolicy,
    add_primers,
    collect_rollouts,
    make_beta_schedule,
)
from torchrl_il.envs import make_env
from torchrl_il.experts import make_expert
from torchrl_il.policies import EnsemblePolicy, make_policy
from torchrl_il.testing import CountingExpert, CountingLearner

TASK = "cartpole_swingup"


@pytest.fixture(scope="module")
def parts():
    env = make_env(TASK)
    expert = make_expert(TASK, action_spec=env.action_spec)
    torch.manual_seed(0)
    learner = make_policy("gaussian", env.observation_spec[keys.OBSERVATION], env.action_spec,
                          num_cells=[32])
    return env.action_spec, expert, learner


def _mixture(parts, **kwargs):
    spec, expert, learner = parts
    return MixturePolicy(expert, learner, action_spec=spec, generator=torch.Generator().manual_seed(1), **kwargs)


def _rollout(policy, num_envs=8, steps=300, episode_steps=100):
    env = add_primers(make_env(TASK, seed=5, num_envs=num_envs, max_episode_steps=episode_steps), policy)
    with torch.no_grad():
        return env.rollout(steps, policy, break_when_any_done=False)


@pytest.mark.parametrize("mode", ["step", "episode"])
def test_beta_zero_and_one_execute_only_one_side(parts, mode):
    for beta, expected in ((0.0, keys.LEARNER_ACTION), (1.0, keys.EXPERT_ACTION)):
        td = _rollout(_mixture(parts, beta=beta, mode=mode))
        assert bool(td.get(keys.EXPERT_ACTED).all()) == (beta == 1.0)
        assert not bool(td.get(keys.EXPERT_ACTED).any()) == (beta == 0.0)
        assert torch.equal(td.get(keys.ACTION), td.get(expected))


def test_fraction_of_expert_steps_matches_beta(parts):
    td = _rollout(_mixture(parts, beta=0.3), num_envs=16, steps=500)
    fraction = td.get(keys.EXPERT_ACTED).float().mean().item()
    # 8000 Bernoulli(0.3) draws: standard error 0.005.
    assert abs(fraction - 0.3) < 0.02
    acted = td.get(keys.EXPERT_ACTED)
    assert torch.equal(td.get(keys.ACTION), torch.where(acted, td.get(keys.EXPERT_ACTION), td.get(keys.LEARNER_ACTION)))


def test_episode_mode_keeps_one_actor_per_episode(parts):
    td = _rollout(_mixture(parts, beta=0.5, mode="episode"), num_envs=16, steps=1000, episode_steps=50)
    acted = td.get(keys.EXPERT_ACTED).squeeze(-1).reshape(16, 20, 50)  # env, episode, step
    assert torch.equal(acted, acted[..., :1].expand_as(acted))
    fraction = acted[..., 0].float().mean().item()
    # 320 episodes: standard error 0.028.
    assert abs(fraction - 0.5) < 0.1


def test_labels_are_always_the_experts(parts):
    spec, expert, _ = parts
    td = _rollout(_mixture(parts, beta=0.5))
    relabelled = expert(td.select(keys.OBSERVATION).clone()).get(keys.EXPERT_ACTION)
    assert torch.equal(td.get(keys.EXPERT_ACTION), relabelled)
    # The learner acted somewhere, and there its action is not the label.
    learner_steps = ~td.get(keys.EXPERT_ACTED).squeeze(-1)
    assert not torch.allclose(td.get(keys.ACTION)[learner_steps], td.get(keys.EXPERT_ACTION)[learner_steps])


def test_dart_noise_is_executed_but_never_stored(parts):
    td = _rollout(_mixture(parts, beta=1.0, expert_noise=0.3))
    spec, expert, _ = parts
    relabelled = expert(td.select(keys.OBSERVATION).clone()).get(keys.EXPERT_ACTION)
    assert torch.equal(td.get(keys.EXPERT_ACTION), relabelled)
    noise = td.get(keys.ACTION) - td.get(keys.EXPERT_ACTION)
    unclipped = td.get(keys.ACTION).abs() < 0.999
    assert 0.25 < noise[unclipped].std().item() < 0.35


def test_stateful_expert_and_learner_keep_state_per_env_across_resets(parts):
    spec = parts[0]
    expert = CountingExpert(spec)
    learner = CountingLearner(spec)
    policy = MixturePolicy(expert, learner, action_spec=spec, beta=0.5,
                           generator=torch.Generator().manual_seed(0))
    # Different episode lengths per env are made by cutting at 37 steps: the envs
    # reset together here, so also check a batch where they reset apart below.
    td = _rollout(policy, num_envs=4, steps=120, episode_steps=37)
    steps_since_reset = td.get(keys.STEP_COUNT).float()
    # Both count the steps of their episode, whoever acted.
    assert torch.allclose(td.get(keys.EXPERT_ACTION), (steps_since_reset * 0.01).expand_as(td.get(keys.EXPERT_ACTION)))
    assert torch.allclose(td.get(keys.LEARNER_ACTION), (steps_since_reset * 0.01).expand_as(td.get(keys.LEARNER_ACTION)))


def test_state_resets_per_env_when_envs_reset_apart(parts):
    spec = parts[0]
    policy = MixturePolicy(CountingExpert(spec), CountingLearner(spec), action_spec=spec, beta=0.5,
                           generator=torch.Generator().manual_seed(0))
    td = TensorDict({keys.OBSERVATION: torch.zeros(2, 5), keys.IS_INIT: torch.ones(2, 1, dtype=torch.bool)}, [2])
    counts = []
    for t in range(6):
        out = policy(td)
        counts.append(out.get(keys.LEARNER_ACTION)[:, 0] / 0.01)
        nxt = out.get(keys.NEXT).clone()
        td = TensorDict({keys.OBSERVATION: torch.zeros(2, 5),
                         keys.IS_INIT: torch.tensor([[False], [t == 2]])}, [2])
        td.update(nxt.exclude(keys.OBSERVATION))
    counts = torch.stack(counts).round().long()
    assert counts[:, 0].tolist() == [0, 1, 2, 3, 4, 5]
    assert counts[:, 1].tolist() == [0, 1, 2, 0, 1, 2]


def test_expert_gate_fires_on_deviation_and_holds(parts):
    spec = parts[0]
    gate = ExpertGate(0.1)
    policy = MixturePolicy(CountingExpert(spec), CountingLearner(spec, scale=0.0), action_spec=spec,
                           gate=gate, hold=3)
    td = TensorDict({keys.OBSERVATION: torch.zeros(1, 5), keys.IS_INIT: torch.ones(1, 1, dtype=torch.bool)}, [1])
    acted = []
    for _ in range(30):
        out = policy(td)
        acted.append(bool(out.get(keys.EXPERT_ACTED)))
        td = TensorDict({keys.OBSERVATION: torch.zeros(1, 5), keys.IS_INIT: torch.zeros(1, 1, dtype=torch.bool)}, [1])
        td.update(out.get(keys.NEXT).clone())
    # The counting expert drifts from the learner's 0 by 0.01 a step; the action
    # range is 2, so the gap passes 10% of it (0.2) after step 20.
    assert acted[:21] == [False] * 21 and all(acted[21:])


def test_ensemble_gate_reads_the_spread(parts):
    spec = parts[0]
    torch.manual_seed(0)
    members = [make_policy("deterministic", Unbounded(shape=(5,)), spec, num_cells=[16]) for _ in range(3)]
    ensemble = EnsemblePolicy(members, action_spec=spec)
    policy = MixturePolicy(parts[1], ensemble, action_spec=spec, gate=EnsembleGate(0.0))
    td = _rollout(policy, num_envs=2, steps=20)
    assert bool(td.get(keys.EXPERT_ACTED).all())  # untrained heads disagree everywhere
    policy.gate = EnsembleGate(1.0)
    td = _rollout(policy, num_envs=2, steps=20)
    assert not bool(td.get(keys.EXPERT_ACTED).any())


def test_multiprocess_collection(parts):
    policy = _mixture(parts, beta=0.5)
    data = collect_rollouts(TASK, policy, 8, episode_steps=100, num_envs=4, workers=2, generator_seed=3)
    assert data.shape == (800,)
    assert sorted(data.get(keys.EPISODE).unique().tolist()) == list(range(8))
    assert abs(data.get(keys.EXPERT_ACTED).float().mean().item() - 0.5) < 0.06
    relabelled = parts[1](data.select(keys.OBSERVATION).clone()).get(keys.EXPERT_ACTION)
    assert torch.equal(data.get(keys.EXPERT_ACTION), relabelled)
    # Worker copies draw their own coins: the two workers' first steps differ.
    acted = data.get(keys.EXPERT_ACTED).reshape(8, 100)
    assert not torch.equal(acted[:4], acted[4:])


def test_rollouts_drop_policy_state():
    spec = make_env(TASK).action_spec
    policy = MixturePolicy(CountingExpert(spec), CountingLearner(spec), action_spec=spec, beta=0.5, mode="episode",
                           generator=torch.Generator().manual_seed(0))
    data = collect_rollouts(TASK, policy, 2, episode_steps=20, num_envs=2)
    names = {k if isinstance(k, str) else k[0] for k in data.keys(True, True)}
    assert names.isdisjoint({"expert_state", "learner_state", "mixture"})
    assert "learner_state" not in data.get(keys.NEXT).keys()


@pytest.mark.parametrize("kind,expected", [
    ("constant", [0.3, 0.3, 0.3]),
    ("linear", [0.3, 0.15, 0.0]),
    ("exponential", [1.0, 0.5, 0.25]),
    ("first_round", [1.0, 0.0, 0.0]),
])
def test_beta_schedules(kind, expected):
    schedule = make_beta_schedule(kind, beta0=0.3, p=0.5, rounds_to_zero=2)
    assert [schedule(i) for i in range(3)] == pytest.approx(expected)
    if kind == "linear":
        assert schedule(7) == 0.0


def test_unknown_schedule_names_the_choices():
    with pytest.raises(ValueError, match="valid schedules: constant, linear, exponential, first_round"):
        make_beta_schedule("cosine")


def test_recurrent_learner_state_follows_the_whole_trajectory(parts):
    """An LSTM learner steps on every observation, whoever acts, and restarts at resets."""
    from tensordict.nn import TensorDictSequential
    from torchrl.modules import LSTMModule, set_recurrent_mode

    spec, expert, _ = parts
    torch.manual_seed(0)
    lstm = LSTMModule(input_size=5, hidden_size=8, in_key=keys.OBSERVATION, out_key="embed")
    head = TensorDictModule(torch.nn.Sequential(torch.nn.Linear(8, 1), torch.nn.Tanh()),
                            in_keys=["embed"], out_keys=[keys.ACTION])
    learner = TensorDictSequential(lstm, head)
    policy = MixturePolicy(expert, learner, action_spec=spec, beta=0.5, generator=torch.Generator().manual_seed(0))
    td = _rollout(policy, num_envs=3, steps=60, episode_steps=25)  # resets at steps 25 and 50
    assert bool(td.get(keys.EXPERT_ACTED).any()) and not bool(td.get(keys.EXPERT_ACTED).all())
    for env in range(3):
        sequence = td[env].select(keys.OBSERVATION, keys.IS_INIT).clone()
        with torch.no_grad(), set_recurrent_mode(True):
            replayed = learner(sequence.unsqueeze(0)).get(keys.ACTION)[0]
        assert torch.allclose(replayed, td[env].get(keys.LEARNER_ACTION), atol=1e-5)
    data = collect_rollouts(TASK, policy, 2, episode_steps=20, num_envs=2)
    assert not any("recurrent_state" in str(k) for k in data.keys(True, True))


@pytest.mark.parametrize("name", ["gaussian", "deterministic"])
def test_direct_learner_action_is_the_policy_mode(parts, name):
    from tensordict.nn import InteractionType, set_interaction_type

    spec, expert, _ = parts
    torch.manual_seed(3)
    learner = make_policy(name, Unbounded(shape=(5,)), spec, num_cells=[32])
    policy = MixturePolicy(expert, learner, action_spec=spec, beta=0.0)
    assert policy._direct is not None
    td = _rollout(policy, num_envs=4, steps=30)
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        mode = learner(td.select(keys.OBSERVATION).clone()).get(keys.ACTION)
    assert torch.allclose(td.get(keys.LEARNER_ACTION), mode, atol=1e-6)


def test_ensemble_dagger_gate_fires_on_spread_or_discrepancy():
    from torchrl_il.collectors import EnsembleDAggerGate

    low, high = torch.tensor([-1.0]), torch.tensor([1.0])
    td = TensorDict({keys.LEARNER_ACTION: torch.tensor([[0.0], [0.0], [0.5], [0.5]]),
                     keys.EXPERT_ACTION: torch.tensor([[0.1], [0.1], [0.0], [0.0]]),
                     keys.ACTION_SPREAD: torch.tensor([[0.01], [0.2], [0.01], [0.2]])}, [4])
    # gaps 0.05, 0.05, 0.25, 0.25 of the range; spreads under and over 0.05
    fires = EnsembleDAggerGate(threshold=0.1, spread_threshold=0.05)(td, low, high).squeeze(-1)
    assert fires.tolist() == [False, True, True, True]


@pytest.mark.parametrize("rule", [{"execute": 3}, {"temporal_ensemble": 0.3}])
def test_a_chunked_learner_replans_after_the_expert_acted(parts, rule):
    """Wherever the expert's action was executed, the learner's next step plans a new chunk."""
    from torchrl_il.policies.chunking import CHUNK_COUNT, CHUNK_STEP

    spec, expert, _ = parts
    torch.manual_seed(0)
    learner = make_policy("deterministic", Unbounded(shape=(5,)), spec, num_cells=[16], chunk=4, **rule)
    policy = MixturePolicy(expert, learner, action_spec=spec, beta=0.3, generator=torch.Generator().manual_seed(2))
    td = _rollout(policy, num_envs=4, steps=60, episode_steps=25)
    acted = td.get(keys.EXPERT_ACTED).squeeze(-1)
    is_init = td.get(keys.IS_INIT).squeeze(-1)
    assert 0 < int(acted.sum()) < acted.numel()
    if "execute" in rule:
        # The index of the next action to execute, after each step: 1 right after a plan.
        after = td.get((keys.NEXT, *CHUNK_STEP)).squeeze(-1)
        before = torch.cat([torch.zeros_like(after[:, :1]), after[:, :-1]], 1)
        # After an expert step the stored chunk counts as executed (the next step must plan).
        assert bool((after[acted] == 3).all())
        planned = is_init | (before >= 3)
        learner_after = after[~acted]
        assert torch.equal(learner_after, torch.where(planned, 1, before + 1)[~acted])
        # A step after an expert step plans: its learner action is the new chunk's first.
        follows_expert = torch.zeros_like(acted)
        follows_expert[:, 1:] = acted[:, :-1] & ~is_init[:, 1:]
        assert bool(follows_expert.any()) and bool(planned[follows_expert].all())
    else:
        count = td.get((keys.NEXT, *CHUNK_COUNT)).squeeze(-1)
        assert bool((count[acted] == 0).all())  # the past predictions are dropped
        previous = torch.cat([torch.zeros_like(count[:, :1]), count[:, :-1]], 1)
        expected = torch.where(is_init, 1, (previous + 1).clamp(max=4))
        assert torch.equal(count[~acted], expected[~acted])
    # The learner's action after an expert step is its fresh plan's first action.
    with torch.no_grad():
        fresh = learner.head(td.select(keys.OBSERVATION).clone()).get(keys.ACTION_CHUNK)[..., 0, :]
    follows_expert = torch.zeros_like(acted)
    follows_expert[:, 1:] = acted[:, :-1]
    torch.testing.assert_close(td.get(keys.LEARNER_ACTION)[follows_expert], fresh[follows_expert])
