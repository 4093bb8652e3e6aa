"""The ACT head: TorchRL's model underneath, acting from the prior's mean or a prior draw, chunks per episode."""

from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.data import Bounded, Unbounded
from torchrl.envs.utils import step_mdp
from torchrl.modules.models import ACTModel

from torchrl_il import keys
from torchrl_il.envs import make_env
from torchrl_il.objectives import make_loss
from torchrl_il.policies import ActionChunkPolicy, make_policy
from torchrl_il.policies.chunking import CHUNK, CHUNK_COUNT, CHUNK_STEP
from torchrl_il.policies.multimodal import ACTNetwork, ACTPolicy, make_act_policy

OBS = Unbounded(shape=(5,))
ACT = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))
SMALL = {"hidden_dim": 16, "num_heads": 2, "feedforward_dim": 32, "latent_dim": 4, "num_cells": (16,)}


def _start(n: int, seed: int = 0) -> TensorDict:
    obs = torch.randn(n, 5, generator=torch.Generator().manual_seed(seed)) * 3
    return TensorDict({keys.OBSERVATION: obs, keys.IS_INIT: torch.ones(n, 1, dtype=torch.bool)}, [n])


# -- the network -----------------------------------------------------------------------
def test_the_network_is_torchrls_act_model_with_its_contract():
    torch.manual_seed(0)
    net = ACTNetwork(5, 2, 4, **SMALL, dropout=0.0)
    assert isinstance(net, ACTModel)
    obs, chunk = torch.randn(3, 5), torch.randn(3, 4, 2)
    pred, mu, log_var = net(obs)  # inference: z = 0, the prior's mean
    assert pred.shape == (3, 4, 2) and not mu.any() and not log_var.any()
    torch.testing.assert_close(pred, net.decode(obs, torch.zeros(3, 4)))
    torch.manual_seed(1)
    pred, mu, log_var = net(obs, chunk)  # training: a draw of the posterior
    torch.manual_seed(1)
    expected_mu, expected_log_var = net.posterior(obs, chunk)
    z = expected_mu + (0.5 * expected_log_var).exp() * torch.randn(3, 4)
    torch.testing.assert_close(mu, expected_mu)
    torch.testing.assert_close(pred, net.decode(obs, z))
    # Several latents per observation broadcast against it.
    many = torch.randn(6, 3, 4)
    torch.testing.assert_close(net.decode(obs, many)[2], net.decode(obs, many[2]))


# -- acting -----------------------------------------------------------------------------
def test_deterministic_acting_decodes_the_prior_mean_without_dropout():
    torch.manual_seed(0)
    policy = make_act_policy(OBS, ACT, chunk=4, dropout=0.5, action_key=keys.ACTION_CHUNK, **SMALL)
    assert policy.training and policy.latent_dim == 0  # no latent held between steps
    td = _start(6)
    with set_interaction_type(InteractionType.DETERMINISTIC):
        a1 = policy(td.clone()).get(keys.ACTION_CHUNK)
        a2 = policy(td.clone()).get(keys.ACTION_CHUNK)
    assert a1.shape == (6, 8)
    torch.testing.assert_close(a1, a2)  # dropout stays out of acting
    assert policy.network.training  # and the mode is restored
    with torch.no_grad():
        policy.eval()
        obs = policy.normalizer(td.get(keys.OBSERVATION))
        expected = policy.from_unit(policy.network.decode(obs, torch.zeros(6, 4)).flatten(-2))
    low, high = ACT.space.low.repeat(4), ACT.space.high.repeat(4)
    torch.testing.assert_close(a1, torch.maximum(torch.minimum(expected, high), low))
    assert ((a1 >= low) & (a1 <= high)).all()


def test_sampling_draws_the_latent_from_the_prior_for_every_plan():
    torch.manual_seed(0)
    policy = make_act_policy(OBS, ACT, chunk=3, action_key=keys.ACTION_CHUNK, **SMALL)
    with torch.no_grad():  # a decoder that reads its latent
        policy.network.latent_out_proj.weight.mul_(20.0)
    td = _start(500)
    with set_interaction_type(InteractionType.RANDOM):
        torch.manual_seed(2)
        a = policy(td.clone()).get(keys.ACTION_CHUNK)
        b = policy(td.clone()).get(keys.ACTION_CHUNK)
    assert (a != b).any(-1).float().mean() > 0.99  # a fresh latent per plan (some entries clipped alike)
    torch.manual_seed(2)
    z = torch.randn(1, 500, 4)
    with torch.no_grad():
        obs = policy.normalizer(td.get(keys.OBSERVATION))
        expected = policy.from_unit(policy.network.eval().decode(obs, z).flatten(-2).clamp(-1, 1)).squeeze(0)
    torch.testing.assert_close(a, expected)


@pytest.mark.parametrize("rule", [{}, {"execute": 2}, {"temporal_ensemble": 0.01}])
def test_a_chunked_act_policy_acts_one_step_at_a_time_the_same_way_each_episode(rule):
    torch.manual_seed(0)
    policy = make_policy("act", OBS, ACT, chunk=4, **SMALL, **rule)
    assert isinstance(policy, ActionChunkPolicy) and isinstance(policy.head, ACTPolicy)

    def episode() -> torch.Tensor:
        td = _start(3)
        observations = torch.randn(6, 3, 5, generator=torch.Generator().manual_seed(1))
        actions = []
        with set_interaction_type(InteractionType.DETERMINISTIC):
            for t in range(6):
                td = policy(td)
                actions.append(td.get(keys.ACTION))
                td = step_mdp(td.set((keys.NEXT, keys.OBSERVATION), observations[t]), keep_other=False)
                td.set(keys.IS_INIT, torch.zeros(3, 1, dtype=torch.bool))
        return torch.stack(actions)

    first = episode()
    assert first.shape == (6, 3, 2)
    torch.testing.assert_close(episode(), first)  # the same observations, the same actions
    if not rule:
        # Receding horizon over all 4: the first 4 steps execute the first plan.
        plan = policy.head(_start(3)).get(keys.ACTION_CHUNK).unflatten(-1, (4, 2))
        torch.testing.assert_close(first[:4], plan.transpose(0, 1))


@pytest.mark.parametrize("rule", [{"execute": 4}, {"temporal_ensemble": 0.2}])
def test_the_chunk_state_resets_per_env(rule):
    env = make_env("point_mass_easy", num_envs=2, seed=0)
    torch.manual_seed(0)
    policy = make_policy("act", env.observation_spec[keys.OBSERVATION], env.action_spec, chunk=4, **SMALL, **rule)
    for transform in policy.make_primer():
        env = env.append_transform(transform)
    td = env.reset()
    state = CHUNK_STEP if "execute" in rule else CHUNK_COUNT
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        for t in range(6):
            td = policy(td)
            position = td.get((keys.NEXT, *state)).squeeze(-1).tolist()
            if t == 3:  # env 0 restarted at step 3, env 1 went on
                assert position == [1, 4]
                # env 0 executes the first action of a plan made at its new state, alone
                # (its chunk, or its past predictions, from the episode before are dropped).
                plan = policy.head(td.select(keys.OBSERVATION).clone()).get(keys.ACTION_CHUNK)
                torch.testing.assert_close(td.get(keys.ACTION)[0], plan[0, :2])
                if "execute" in rule:
                    torch.testing.assert_close(td.get((keys.NEXT, *CHUNK))[0], plan[0].unflatten(-1, (4, 2)))
            td = step_mdp(env.step(td))
            if t == 2:
                td.set("_reset", torch.tensor([[True], [False]]))
                td = env.reset(td)
                assert td.get(keys.IS_INIT).squeeze(-1).tolist() == [True, False]


# -- training and checkpoints ---------------------------------------------------------
def test_the_head_learns_a_chunk_map_and_acts_it_from_the_prior_mean():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    policy = make_act_policy(Unbounded(shape=(2,)), Bounded(-1, 1, shape=(1,)), chunk=3, dropout=0.0, **SMALL)
    loss = make_loss(policy)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)

    def batch(n):
        obs = torch.rand(n, 2, generator=gen) * 2 - 1
        chunk = torch.stack([0.8 * obs[:, 0], 0.8 * obs[:, 1], 0.4 * (obs[:, 0] - obs[:, 1])], -1)
        return obs, chunk

    for _ in range(300):
        obs, chunk = batch(128)
        out = loss(TensorDict({keys.OBSERVATION: obs, keys.EXPERT_ACTION: chunk}, [128]))
        optimizer.zero_grad()
        out["loss_bc"].backward()
        optimizer.step()
    obs, chunk = batch(500)
    with torch.no_grad():
        error = (policy.act(obs) - chunk).abs().mean()
    assert error < 0.1, error


def test_a_checkpoint_restores_the_policy_without_running_code():
    torch.manual_seed(0)
    policy = make_policy("act", OBS, ACT, chunk=4, **SMALL)
    file = io.BytesIO()
    torch.save(policy.state_dict(), file)
    file.seek(0)
    torch.manual_seed(1)
    restored = make_policy("act", OBS, ACT, chunk=4, **SMALL)
    restored.load_state_dict(torch.load(file, weights_only=True))
    td = _start(4)
    with set_interaction_type(InteractionType.DETERMINISTIC):
        torch.testing.assert_close(restored(td.clone()).get(keys.ACTION), policy(td.clone()).get(keys.ACTION))
    with pytest.raises(NotImplementedError):
        policy.head.log_prob(torch.zeros(1, 5), torch.zeros(1, 8))


# -- the options --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"hidden_dim": 15}, "hidden_dim must be an even number of at least 2, got 15"),
        ({"num_heads": 3}, "num_heads must be at least 1 and divide hidden_dim=64, got 3"),
        ({"encoder_layers": 0}, "encoder_layers must be at least 1, got 0"),
        ({"decoder_layers": 0}, "decoder_layers must be at least 1, got 0"),
        ({"latent_dim": 0}, "latent_dim must be at least 1, got 0"),
        ({"dropout": 1.0}, r"dropout must be in \[0, 1\), got 1.0"),
        ({"activation": "swish"}, "unknown activation 'swish'; valid choices: relu, tanh, elu, gelu"),
        ({"chunk": 0}, "chunk must be at least 1, got 0"),
    ],
)
def test_bad_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        make_act_policy(OBS, ACT, **options)
