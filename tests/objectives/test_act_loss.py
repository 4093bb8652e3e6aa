"""The ACT head's loss: L1 reconstruction plus the weighted KL, by hand, masked, and as TorchRL's ``ACTLoss``."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch.distributions import Normal, kl_divergence
from torchrl.data import Bounded, Unbounded
from torchrl.objectives import ACTLoss as TorchRLACTLoss

from torchrl_il import keys
from torchrl_il.objectives import ACTLoss, ActionChunkLoss, make_loss
from torchrl_il.policies import make_policy
from torchrl_il.policies.multimodal import make_act_policy

OBS = Unbounded(shape=(3,))
WIDE = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))
CENTER, HALF = torch.tensor([0.0, -0.75]), torch.tensor([1.0, 1.25])
K = 3
SMALL = {"hidden_dim": 16, "num_heads": 2, "feedforward_dim": 32, "latent_dim": 4, "num_cells": (16,),
         "dropout": 0.0}


def _policy(chunk: int = K):
    torch.manual_seed(0)
    policy = make_act_policy(OBS, WIDE, chunk=chunk, **SMALL)
    policy.normalizer.loc.copy_(torch.tensor([0.5, -1.0, 2.0]))
    policy.normalizer.scale.copy_(torch.tensor([2.0, 0.5, 1.0]))
    return policy


def _batch(n: int = 4, seed: int = 1):
    gen = torch.Generator().manual_seed(seed)
    observation = torch.randn(n, 3, generator=gen) * 2
    # Labels strictly inside the bounds, [n, K * 2] step-major.
    action = (CENTER + HALF * (1.8 * torch.rand(n, K, 2, generator=gen) - 0.9)).flatten(-2)
    return observation, action


def test_the_loss_is_the_hand_computed_l1_plus_weighted_kl_over_the_valid_steps():
    policy = _policy()
    observation, action = _batch()
    pad = torch.tensor([[False, False, False], [False, False, True], [False, True, True], [False, False, False]])
    noise = torch.tensor([[0.3, -1.2, 0.5, 0.0], [1.5, 0.1, -0.4, 0.9], [-0.7, 0.4, 0.2, -1.1], [0.0, 2.0, 0.3, 0.1]])
    # By hand: the labels onto [-1, 1] by the bounds, the observation standardized,
    # one reparameterized draw of the posterior, the chunk decoded from it.
    unit = ((action.unflatten(-1, (K, 2)) - CENTER) / HALF)
    obs = (observation - torch.tensor([0.5, -1.0, 2.0])) / torch.tensor([2.0, 0.5, 1.0])
    mu, log_var = policy.network.posterior(obs, unit, pad)
    z = mu + torch.exp(0.5 * log_var) * noise
    decoded = policy.network.decode(obs, z)
    total = count = task_error = 0.0
    for i in range(4):
        for j in range(K):
            if not pad[i, j]:
                total = total + (decoded[i, j] - unit[i, j]).abs().sum() / 2
                task_error = task_error + ((decoded[i, j].clamp(-1, 1) - unit[i, j]).abs() * HALF).sum() / 2
                count += 1
    expected_reconstruction = total / count
    expected_kl = kl_divergence(Normal(mu, torch.exp(0.5 * log_var)), Normal(0.0, 1.0)).sum(-1).mean()
    reconstruction, kl, error = policy.cvae_terms(observation, action, pad, noise)
    torch.testing.assert_close(reconstruction, expected_reconstruction)
    torch.testing.assert_close(kl, expected_kl)
    torch.testing.assert_close(error, task_error.detach() / count)
    # The loss module draws the noise and weighs the KL by kl_weight.
    td = TensorDict({keys.OBSERVATION: observation, keys.EXPERT_ACTION: action, keys.CHUNK_IS_PAD: pad}, [4])
    torch.manual_seed(3)
    out = ACTLoss(policy, label_margin=0.0, kl_weight=2.5)(td)
    torch.manual_seed(3)
    replayed = policy.cvae_terms(observation, action, pad, torch.randn(4, 4))
    torch.testing.assert_close(out["loss_bc"], replayed[0] + 2.5 * replayed[1])
    torch.testing.assert_close(out["reconstruction"], replayed[0])
    torch.testing.assert_close(out["kl"], replayed[1])
    torch.testing.assert_close(out["action_error"], replayed[2])  # in training mode
    assert out["loss_bc"].requires_grad and not out["kl"].requires_grad and not out["action_error"].requires_grad


def test_the_padded_steps_change_nothing():
    policy = _policy()
    observation, action = _batch()
    pad = torch.tensor([[False, False, True], [False, True, True], [False, False, False], [False, False, True]])
    other = action.unflatten(-1, (K, 2)).clone()
    other[pad] = CENTER + 0.5 * HALF  # other labels where the episode has ended
    noise = torch.randn(4, 4)
    with torch.no_grad():
        first = policy.cvae_terms(observation, action, pad, noise)
        second = policy.cvae_terms(observation, other.flatten(-2), pad, noise)
        unmasked = policy.cvae_terms(observation, other.flatten(-2), None, noise)
    for a, b in zip(first, second):
        torch.testing.assert_close(a, b)
    assert not torch.allclose(first[0], unmasked[0])


def test_the_loss_is_torchrls_act_loss_on_the_unit_chunk_and_normalized_observation():
    policy = _policy()
    actor = TensorDictModule(policy.network, in_keys=["observation", "action_chunk"],
                             out_keys=["action_pred", "mu", "log_var"])
    reference = TorchRLACTLoss(actor, kl_weight=10.0)
    observation, action = _batch(64, seed=2)
    torch.manual_seed(5)
    ours = ACTLoss(policy, label_margin=0.0)(TensorDict({keys.OBSERVATION: observation,
                                                         keys.EXPERT_ACTION: action}, [64]))
    torch.manual_seed(5)
    theirs = reference(TensorDict({"observation": policy.normalizer(observation),
                                   ("vla_action", "chunk"): policy.to_unit(action).unflatten(-1, (K, 2))}, [64]))
    torch.testing.assert_close(ours["loss_bc"], theirs["loss_act"])
    torch.testing.assert_close(ours["reconstruction"], theirs["loss_reconstruction"])
    torch.testing.assert_close(ours["kl"], theirs["loss_kl"])


def test_in_evaluation_the_action_error_is_the_deterministic_chunks():
    policy = _policy()
    observation, action = _batch(50, seed=4)
    pad = torch.zeros(50, K, dtype=torch.bool)
    pad[::3, 2] = True
    loss = ACTLoss(policy, label_margin=0.0).eval()
    out = loss(TensorDict({keys.OBSERVATION: observation, keys.EXPERT_ACTION: action, keys.CHUNK_IS_PAD: pad}, [50]))
    with torch.no_grad():
        expected = policy.masked_mean((policy.act(observation) - action).abs(), pad)
    torch.testing.assert_close(out["action_error"], expected)


def test_a_chunked_act_policy_trains_on_the_next_k_labels():
    torch.manual_seed(0)
    policy = make_policy("act", OBS, WIDE, chunk=K, **SMALL)
    loss = make_loss(policy, label_margin=0.0, kl_weight=1.0)
    assert type(loss) is ActionChunkLoss and type(loss.head_loss) is ACTLoss and loss.head_loss.kl_weight == 1.0
    episode = torch.tensor([0, 0, 0, 0, 1, 1])
    label = torch.stack([0.1 * torch.arange(6.0), -0.1 * torch.arange(6.0)], -1)
    data = TensorDict({keys.OBSERVATION: torch.randn(6, 3), keys.EXPERT_ACTION: label, keys.EPISODE: episode}, [6])
    batch = loss.prepare(data).select(*loss.in_keys)
    torch.manual_seed(7)
    out = loss(batch)
    torch.manual_seed(7)
    head = policy.head
    chunk, pad = batch[keys.EXPERT_ACTION_CHUNK], batch[keys.CHUNK_IS_PAD]
    assert pad.tolist()[2] == [False, False, True] and pad.tolist()[4] == [False, False, True]
    replayed = head.cvae_terms(batch[keys.OBSERVATION], chunk.flatten(-2), pad, torch.randn(6, SMALL["latent_dim"]))
    torch.testing.assert_close(out["loss_bc"], replayed[0] + replayed[1])


def test_make_loss_picks_the_act_loss_and_checks_its_options():
    policy = make_act_policy(OBS, WIDE, **SMALL)
    assert type(make_loss(policy)) is ACTLoss and make_loss(policy).kl_weight == 10.0
    with pytest.raises(ValueError, match="unknown option 'bandwidth' of ACTLoss; valid options: kl_weight"):
        make_loss(policy, bandwidth=1.0)
    with pytest.raises(ValueError, match="kl_weight must be at least 0, got -1.0"):
        make_loss(policy, kl_weight=-1.0)
