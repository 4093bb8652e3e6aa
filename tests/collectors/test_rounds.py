"""Batches of a round stepped side by side give what they give one at a time."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Unbounded

from torchrl_il import keys
from torchrl_il.collectors import EnsembleGate, ExpertGate, GatedTakeovers, RoundContext, collect_rollouts
from torchrl_il.envs import EnvPool, make_env
from torchrl_il.experts import make_expert
from torchrl_il.policies import EnsemblePolicy, make_policy

TASK = "cartpole_swingup"


@pytest.fixture(scope="module")
def parts():
    spec = make_env(TASK).action_spec
    expert = make_expert(TASK, action_spec=spec)
    torch.manual_seed(0)
    members = [make_policy("deterministic", Unbounded(shape=(5,)), spec, num_cells=[16]) for _ in range(3)]
    return spec, expert, EnsemblePolicy(members, action_spec=spec)


def _context(parts, *, num_envs, envs=None, index=1, labels=60, **kwargs):
    spec, expert, learner = parts
    return RoundContext(index=index, seed=20, task=TASK, expert=expert, learner=learner, action_spec=spec,
                        labels=labels, episode_steps=30, episodes=2, num_envs=num_envs, envs=envs, **kwargs)


def _same(a, b):
    assert sorted(a.keys(True, True), key=str) == sorted(b.keys(True, True), key=str)
    for key in a.keys(True, True):
        assert torch.equal(a.get(key), b.get(key)), key


@pytest.mark.parametrize("gate", [EnsembleGate(0.137), ExpertGate(0.3)], ids=["ensemble", "expert"])
@pytest.mark.parametrize("pooled", [False, True])
def test_side_by_side_batches_equal_one_at_a_time(parts, gate, pooled):
    with EnvPool() as pool:
        context = _context(parts, num_envs=8, envs=pool if pooled else None)
        policy = context.mixture(gate=gate, hold=3)
        assert context.side_by_side(policy) == 4
        together = context.rollout_batches(policy, 1, 3)
        apart = [context.rollouts(policy, batch) for batch in (1, 2, 3)]
    assert len(together) == 3
    for a, b in zip(together, apart):
        _same(a, b)
    acted = torch.cat([d.get(keys.EXPERT_ACTED) for d in apart])
    assert 0 < int(acted.sum()) < acted.numel()  # the gate fired on some steps only


def test_side_by_side_only_where_it_changes_nothing(parts):
    context = _context(parts, num_envs=8)
    assert context.side_by_side(context.mixture(beta=0.5)) == 1  # the coin's draws
    assert context.side_by_side(context.mixture(gate=ExpertGate(0.3), expert_noise=0.1)) == 1
    assert _context(parts, num_envs=3).side_by_side(context.mixture(gate=ExpertGate(0.3))) == 1
    assert _context(parts, num_envs=8, workers=2).side_by_side(context.mixture(gate=ExpertGate(0.3))) == 1
    with pytest.raises(ValueError, match="count must be at least 1"):
        context.rollout_batches(context.mixture(gate=ExpertGate(0.3)), 0, 0)


@pytest.mark.parametrize(("threshold", "labels"), [(0.0, 10), (0.137, 200), (10.0, 40)])
def test_gated_round_is_the_same_whatever_the_width(parts, threshold, labels):
    # The first batch is enough; several batches; the gate never fires and the step
    # limit ends the round.
    wide, narrow = (GatedTakeovers(EnsembleGate(threshold), hold=3) for _ in range(2))
    with EnvPool() as pool:
        for index in (1, 2):  # the second round starts from the first round's yield
            a = wide.collect(_context(parts, num_envs=8, envs=pool, index=index, labels=labels))
            b = narrow.collect(_context(parts, num_envs=2, index=index, labels=labels))
            _same(a.transitions, b.transitions)
            assert (a.expert_queries, a.env_steps, a.episodes, a.takeovers, a.info) == (
                b.expert_queries, b.env_steps, b.episodes, b.takeovers, b.info)
            if threshold == 0.0:
                assert a.episodes == 2
            elif threshold == 10.0:
                assert a.labels == 0 and a.env_steps >= 10 * labels
            else:
                assert 2 < a.episodes and a.labels >= labels


class _RowsTogether(torch.nn.Module):
    # A learner whose action for a row depends on the other rows: what a kernel
    # chosen by shape can do to the last bits, made large.
    def forward(self, observation):
        return torch.tanh(observation[..., :1] + 1e-3 * observation[..., :1].sum(0))


def test_the_probe_tells_rows_apart(parts):
    from tensordict.nn import TensorDictModule

    from torchrl_il.collectors.rounds import acts_block_by_block

    spec, expert, ensemble = parts
    env = make_env(TASK, num_envs=8, max_episode_steps=30)
    mixing = TensorDictModule(_RowsTogether(), in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION])
    context = _context(parts, num_envs=8)
    assert not acts_block_by_block(
        RoundContext(**{**context.__dict__, "learner": mixing}).mixture(gate=ExpertGate(0.3)), env, 2)
    # The scripted expert as the learner: elementwise arithmetic, the same row by row.
    alone = TensorDictModule(lambda obs: expert(TensorDict({keys.OBSERVATION: obs}, obs.shape[:-1]))[
        keys.EXPERT_ACTION], in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION])
    assert acts_block_by_block(RoundContext(**{**context.__dict__, "learner": alone}).mixture(
        gate=ExpertGate(0.3)), env, 2)


def test_the_probe_passes_over_a_declared_entry_the_policy_leaves_unwritten():
    from tensordict.nn import TensorDictModule

    from torchrl_il.collectors.rounds import acts_block_by_block

    class _Partial(TensorDictModule):
        """Writes the action, and declares an entry it writes only for a batch of one."""

        def forward(self, tensordict):
            tensordict.set(keys.ACTION, torch.tanh(tensordict.get(keys.OBSERVATION)[..., :1]))
            if tensordict.shape[0] == 1:
                tensordict.set("maybe", torch.zeros(1, 1))
            return tensordict

    env = make_env(TASK, num_envs=4, max_episode_steps=30)
    policy = _Partial(lambda obs: obs, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION, "maybe"])
    assert acts_block_by_block(policy, env, 2)
    # Written for a block alone but not for the whole batch: not the same entries.
    assert not acts_block_by_block(policy, env, 1)
    env.close()


def test_blocks_stepped_side_by_side_leave_an_entry_no_block_writes_unset():
    from tensordict.nn import TensorDictModule

    from torchrl_il.collectors.rounds import _Chunked

    class _Declares(TensorDictModule):
        """Writes the action; declares an entry it writes only when a row's observation is positive."""

        def forward(self, tensordict):
            obs = tensordict.get(keys.OBSERVATION)
            tensordict.set(keys.ACTION, 2 * obs)
            if bool((obs > 0).any()):
                tensordict.set("maybe", obs)
            return tensordict

    policy = _Chunked(_Declares(lambda obs: obs, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION, "maybe"]), 2)
    td = policy(TensorDict({keys.OBSERVATION: -torch.ones(4, 1)}, [4]))
    torch.testing.assert_close(td.get(keys.ACTION), -2 * torch.ones(4, 1))
    assert "maybe" not in td.keys()
    # Written for one block and not for the other: refused, not padded.
    with pytest.raises(RuntimeError, match="wrote 'maybe' for some blocks of environments and not for others"):
        policy(TensorDict({keys.OBSERVATION: torch.tensor([[-1.0], [-1.0], [1.0], [1.0]])}, [4]))


def test_a_diffusion_learner_draws_the_same_noise_in_a_repeated_round(parts):
    """Its held noise restarts from the batch's seed: a resumed round replays the killed one."""
    spec, expert, _ = parts
    torch.manual_seed(0)
    learner = make_policy("diffusion", Unbounded(shape=(5,)), spec, num_cells=[16], ddim_steps=2)
    context = RoundContext(index=0, seed=20, task=TASK, expert=expert, learner=learner, action_spec=spec,
                           labels=60, episode_steps=30, episodes=2, num_envs=2)
    policy = context.mixture(gate=ExpertGate(0.3))
    assert context.side_by_side(policy) == 1  # the learner draws from its own generator
    first = context.rollouts(policy, 0)
    learner.initial_latent(torch.zeros(7, 5))  # the generator moves on, as another episode would
    _same(context.rollouts(policy, 0), first)
    # The noise matters: the same batch from other noise acts otherwise.
    learner.reseed(99)
    with torch.no_grad():
        moved = collect_rollouts(TASK, policy, 2, episode_steps=30, seed=20, num_envs=2)
    assert not torch.equal(moved.get(keys.LEARNER_ACTION), first.get(keys.LEARNER_ACTION))
