"""Action chunks: the heads that predict them, receding horizon, temporal ensembling, state across resets."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, TensorDictModule, set_interaction_type
from torch import nn
from torchrl.data import Bounded, Unbounded
from torchrl.envs.utils import step_mdp

from torchrl_il import keys
from torchrl_il.envs import make_env
from torchrl_il.policies import CHUNK_HEADS, ActionChunkPolicy, make_policy
from torchrl_il.policies.chunking import CHUNK, CHUNK_COUNT, CHUNK_STEP, check_chunking
from torchrl_il.policies.multimodal import LATENT

OBS = Unbounded(shape=(5,))
ACT = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))


class _Planner(nn.Module):
    """A toy head: the chunk planned at call ``c`` holds ``0.01 * (10 * c + j)`` at step ``j``.

    The calls are counted, so a test sees when the policy planned and which plan it executes.
    """

    def __init__(self, chunk: int, act_dim: int) -> None:
        super().__init__()
        self.chunk, self.act_dim = chunk, act_dim
        self.calls = 0

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        value = 0.01 * (10 * self.calls + torch.arange(self.chunk, dtype=torch.float32))
        self.calls += 1
        return value[:, None].expand(*observation.shape[:-1], self.chunk, self.act_dim).clone()


def _toy(chunk: int, act_dim: int = 1, **options) -> tuple[ActionChunkPolicy, _Planner]:
    planner = _Planner(chunk, act_dim)
    head = TensorDictModule(planner, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION_CHUNK])
    spec = Bounded(-1, 1, shape=(act_dim,))
    return ActionChunkPolicy(head, spec, chunk=chunk, **options), planner


def _steps(policy, observations, is_init):
    """Runs ``policy`` over ``[T, B, obs]`` observations, carrying its next state as TorchRL does."""
    td = TensorDict({keys.OBSERVATION: observations[0], keys.IS_INIT: is_init[0]}, observations.shape[1:2])
    actions = []
    for t in range(observations.shape[0]):
        out = policy(td)
        actions.append(out.get(keys.ACTION))
        if t + 1 < observations.shape[0]:
            td = step_mdp(out.set((keys.NEXT, keys.OBSERVATION), observations[t + 1]), keep_other=False)
            td.set(keys.IS_INIT, is_init[t + 1])
    return torch.stack(actions)


@pytest.mark.parametrize("name", CHUNK_HEADS)
@pytest.mark.parametrize("rule", [{}, {"execute": 2}, {"temporal_ensemble": 0.5}])
def test_chunked_heads_act_one_bounded_step_deterministically(name, rule):
    torch.manual_seed(0)
    policy = make_policy(name, OBS, ACT, chunk=4, num_cells=(32,), **rule)
    assert isinstance(policy, ActionChunkPolicy)
    td = TensorDict({keys.OBSERVATION: torch.randn(6, 5) * 10, keys.IS_INIT: torch.zeros(6, 1, dtype=torch.bool)}, [6])
    latent_dim = getattr(policy.head, "latent_dim", 0)
    if latent_dim:  # the diffusion head acts with the noise it holds for the episode, over the whole chunk
        assert latent_dim == 4 * 2
        td.set(LATENT, torch.randn(6, latent_dim))
    with set_interaction_type(InteractionType.DETERMINISTIC):
        a1 = policy(td.clone()).get(keys.ACTION)
        a2 = policy(td.clone()).get(keys.ACTION)
        chunk = policy.head(td.clone()).get(keys.ACTION_CHUNK)
    # The head predicts 4 actions (flattened for the diffusion head); the policy executes one.
    assert chunk.shape in {(6, 4, 2), (6, 8)}
    assert a1.shape == (6, 2)
    torch.testing.assert_close(a1, a2)
    # Without a chunk held there is one plan: its first action.
    torch.testing.assert_close(a1, chunk.reshape(6, 4, 2)[:, 0])
    assert (a1 >= ACT.space.low).all() and (a1 <= ACT.space.high).all()
    with set_interaction_type(InteractionType.RANDOM):
        s = policy(td.clone()).get(keys.ACTION)
    assert (s >= ACT.space.low).all() and (s <= ACT.space.high).all()


@pytest.mark.parametrize("execute, plans", [(None, [0, 4, 8]), (3, [0, 3, 6, 9]), (1, list(range(10)))])
def test_receding_horizon_replans_exactly_every_e_steps(execute, plans):
    policy, planner = _toy(4, execute=execute)
    steps = 10
    is_init = torch.zeros(steps, 1, 1, dtype=torch.bool)
    is_init[0] = True
    actions = _steps(policy, torch.zeros(steps, 1, 1), is_init)[:, 0, 0]
    assert planner.calls == len(plans)
    # Step t executes action (t - last plan) of the plan made then, the plan of call index(plan).
    expected = []
    for t in range(steps):
        last = max(p for p in plans if p <= t)
        expected.append(0.01 * (10 * plans.index(last) + (t - last)))
    torch.testing.assert_close(actions, torch.tensor(expected))


def test_temporal_ensembling_is_acts_weighted_mean():
    k, m = 3, 0.5
    policy, planner = _toy(k, temporal_ensemble=m)
    steps = 6
    is_init = torch.zeros(steps, 1, 1, dtype=torch.bool)
    is_init[0] = True
    actions = _steps(policy, torch.zeros(steps, 1, 1), is_init)[:, 0, 0]
    assert planner.calls == steps  # a chunk is planned at every step
    for t in range(steps):
        # The plans made at steps s = t - k + 1 .. t (from the episode's start) predict step t
        # with their action t - s; ACT weighs them exp(-m * i), i = 0 the oldest.
        made = [s for s in range(max(0, t - k + 1), t + 1)]
        predictions = [0.01 * (10 * s + (t - s)) for s in made]
        weights = [math.exp(-m * i) for i in range(len(made))]
        expected = sum(w * p for w, p in zip(weights, predictions)) / sum(weights)
        assert actions[t].item() == pytest.approx(expected, rel=1e-6), t
    # m = 0 is the plain mean of the predictions for this step.
    plain, _ = _toy(k, temporal_ensemble=0.0)
    actions = _steps(plain, torch.zeros(steps, 1, 1), is_init)[:, 0, 0]
    assert actions[4].item() == pytest.approx((0.01 * (20 + 2) + 0.01 * (30 + 1) + 0.01 * 40) / 3, rel=1e-6)


@pytest.mark.parametrize("rule", [{"execute": 4}, {"temporal_ensemble": 0.2}])
def test_chunk_state_resets_per_env_when_envs_reset_apart(rule):
    """Two envs resetting at different times: each environment's chunk restarts at its own reset."""
    env = make_env("cartpole_balance", num_envs=2, seed=0)
    policy, _ = _toy(4, **rule)
    twin, _ = _toy(4, **rule)  # the same policy, run on env 1 alone
    for transform in policy.make_primer():
        env = env.append_transform(transform)
    td = env.reset()
    both, alone = [], []
    alone_td = td[1:].clone()
    for t in range(8):
        td = policy(td)
        alone_td = twin(alone_td)
        both.append(td.get(keys.ACTION)[:, 0].clone())
        alone.append(alone_td.get(keys.ACTION)[:, 0].clone())
        state = CHUNK_STEP if "execute" in rule else CHUNK_COUNT
        steps_in_chunk = td.get((keys.NEXT, *state)).squeeze(-1).tolist()
        if t == 3:  # env 0 started its episode at step 3: one action into its new chunk
            assert steps_in_chunk[0] == 1
        td = step_mdp(env.step(td))
        alone_td = step_mdp(alone_td.set((keys.NEXT, keys.OBSERVATION), td[1:].get(keys.OBSERVATION)),
                            keep_other=False)
        alone_td.set(keys.IS_INIT, torch.zeros(1, 1, dtype=torch.bool))
        if t == 2:  # only env 0 starts a new episode here
            td.set("_reset", torch.tensor([[True], [False]]))
            td = env.reset(td)
            assert td.get(keys.IS_INIT).squeeze(-1).tolist() == [True, False]
    both, alone = torch.stack(both), torch.stack(alone)
    # Env 1 never reset: it acts as the same policy run on it alone, the head's calls for
    # env 0 notwithstanding (its plans are call 0 and, at step 4, the plan made then).
    if "execute" in rule:
        # The head plans for the whole batch (calls 0 .. 3 at steps 0, 3, 4, 7); each env takes
        # a plan only where it starts an episode or has executed its chunk. Env 0 plans at 0,
        # at its reset (step 3, call 1) and 4 steps later (step 7, call 3); env 1 at 0 and 4.
        assert both[:, 0].tolist() == pytest.approx([0.0, 0.01, 0.02, 0.10, 0.11, 0.12, 0.13, 0.30])
        assert both[:, 1].tolist() == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.20, 0.21, 0.22, 0.23])
    else:
        # With a plan at every step the calls are the steps, for the batch and for env 1 run
        # alone: env 1, which never reset, acts as it would alone; env 0 after its reset
        # averages only the plans made since (step 3 executes plan 3's first action).
        torch.testing.assert_close(both[:, 1], alone[:, 0])
        assert both[3, 0].item() == pytest.approx(0.3)
        torch.testing.assert_close(both[:3, 0], both[:3, 1])
        torch.testing.assert_close(both[5, 0], alone[2, 0] + 0.3, rtol=0, atol=1e-6)


def test_chunk_one_is_the_head_itself():
    torch.manual_seed(0)
    plain = make_policy("gaussian", OBS, ACT, num_cells=(16,))
    torch.manual_seed(0)
    same = make_policy("gaussian", OBS, ACT, num_cells=(16,), chunk=1, execute=1)
    assert type(same) is type(plain) and not isinstance(same, ActionChunkPolicy)
    assert plain.state_dict().keys() == same.state_dict().keys()
    assert all(torch.equal(plain.state_dict()[k], same.state_dict()[k]) for k in plain.state_dict())


def test_the_diffusion_head_holds_one_noise_for_the_whole_chunk_and_episode():
    policy = make_policy("diffusion", OBS, ACT, chunk=3, execute=1, num_cells=(16,), ddim_steps=2)
    primer = policy.make_primer()
    assert {key for transform in primer for key in transform.primers.keys(True, True)} >= {CHUNK, CHUNK_STEP, LATENT}
    steps = 4
    is_init = torch.zeros(steps, 2, 1, dtype=torch.bool)
    is_init[0] = True
    td = TensorDict({keys.OBSERVATION: torch.randn(2, 5), keys.IS_INIT: is_init[0]}, [2])
    latents = []
    with set_interaction_type(InteractionType.DETERMINISTIC):
        for t in range(steps):
            out = policy(td)
            latents.append(out.get((keys.NEXT, "policy_state", "latent")).clone())
            td = step_mdp(out.set((keys.NEXT, keys.OBSERVATION), torch.randn(2, 5)), keep_other=False)
            td.set(keys.IS_INIT, torch.zeros(2, 1, dtype=torch.bool))
    assert latents[0].shape == (2, 3 * 2)
    assert all(torch.equal(latent, latents[0]) for latent in latents)


@pytest.mark.parametrize("args, message", [
    (("gaussian", 0), "chunk must be an integer of at least 1, got 0"),
    (("gaussian", 4, 5), r"execute must be in \[1, chunk=4\], got 5"),
    (("gaussian", 4, 0), r"execute must be in \[1, chunk=4\], got 0"),
    (("gaussian", 4, 2, 0.1), "temporal_ensemble plans at every step; it cannot be set beside execute=2"),
    (("gaussian", 4, None, -1.0), "temporal_ensemble must be at least 0, got -1.0"),
    (("gaussian", 1, None, 0.1), "temporal_ensemble needs chunk above 1"),
    (("mog", 4), "chunk=4 is not available with policy=mog; the heads that take action chunks: "
                 "gaussian, deterministic, diffusion, act"),
])
def test_bad_chunking_options_are_refused_in_one_line(args, message):
    with pytest.raises(ValueError, match=message) as err:
        check_chunking(*args)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=message):
        make_policy(args[0], OBS, ACT, chunk=args[1], execute=(args + (None,))[2],
                    temporal_ensemble=(args + (None, None))[3])


def test_an_ensemble_of_chunked_members_is_refused():
    from torchrl_il.policies import EnsemblePolicy

    members = [make_policy("deterministic", OBS, ACT, chunk=2, num_cells=(8,)) for _ in range(2)]
    with pytest.raises(ValueError, match=r"an ensemble's members cannot execute action chunks \(policy.chunk > 1\)"):
        EnsemblePolicy(members, action_spec=ACT)
