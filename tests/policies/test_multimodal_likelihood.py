"""Exact likelihoods, shapes and a two-mode fit of the mixture, autoregressive and flow heads."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torch import distributions as D
from torchrl.data import Bounded, Unbounded

from torchrl_il import keys
from torchrl_il.objectives import AutoregressiveLoss, MoGLoss, RealNVPLoss, make_loss
from torchrl_il.policies.multimodal import (
    AutoregressivePolicy,
    MixtureOfGaussiansPolicy,
    RealNVPPolicy,
    make_autoregressive_policy,
    make_mog_policy,
    make_realnvp_policy,
)

OBS_DIM = 3
OBS = Unbounded(shape=(OBS_DIM,))
WIDE = Bounded(low=torch.tensor([-2.0, 0.0]), high=torch.tensor([2.0, 1.0]), shape=(2,))
SMALL = {"num_cells": (32, 32)}

FACTORIES = {
    "mog": make_mog_policy,
    "autoregressive": make_autoregressive_policy,
    "realnvp": lambda obs, act, **kw: make_realnvp_policy(obs, act, coupling_cells=(32, 32), **kw),
}


def _box(dim: int, bound: float = 2.0) -> Bounded:
    return Bounded(low=-bound, high=bound, shape=(dim,))


def _randomize_weights(policy: torch.nn.Module, std: float) -> None:
    """Weights far from the initial ones (a flow's couplings start as the identity)."""
    gen = torch.Generator().manual_seed(3)
    for module in policy.modules():
        if isinstance(module, torch.nn.Linear):
            with torch.no_grad():
                module.weight.copy_(std * torch.randn(module.weight.shape, generator=gen))
                module.bias.copy_(std * torch.randn(module.bias.shape, generator=gen))


def test_mog_log_prob_is_the_mixture_same_family_density():
    torch.manual_seed(0)
    policy = make_mog_policy(OBS, WIDE, num_components=4, **SMALL)
    observation = torch.randn(7, OBS_DIM)
    action = WIDE.rand((7,))
    logits, loc, scale = policy.mixture_parameters(policy.normalizer(observation))
    # The same mixture, in the task's units.
    center, half = policy.center, policy.half_width
    reference = D.MixtureSameFamily(
        D.Categorical(logits=logits),
        D.Independent(D.Normal(center + half * loc, half * scale), 1),
    )
    torch.testing.assert_close(policy.log_prob(observation, action), reference.log_prob(action))


def test_mog_acts_with_the_heaviest_component_mean_clamped():
    torch.manual_seed(0)
    policy = make_mog_policy(OBS, WIDE, num_components=3, **SMALL)
    observation = torch.randn(5, OBS_DIM)
    logits, loc, _ = policy.mixture_parameters(policy.normalizer(observation))
    heaviest = loc[torch.arange(5), logits.argmax(-1)].clamp(-1, 1)
    torch.testing.assert_close(policy.act(observation), policy.from_unit(heaviest))


@pytest.mark.parametrize("act_dim", [2, 3])
def test_realnvp_log_prob_is_base_density_minus_log_det_jacobian(act_dim):
    torch.manual_seed(0)
    action_spec = _box(act_dim)
    policy = make_realnvp_policy(OBS, action_spec, num_cells=(16,), coupling_cells=(16,)).double()
    _randomize_weights(policy, std=0.3)
    observation = torch.randn(OBS_DIM, dtype=torch.float64)
    noise = 0.7 * torch.randn(act_dim, dtype=torch.float64)
    action = policy.noise_to_action(observation, noise)
    jacobian = torch.autograd.functional.jacobian(lambda z: policy.noise_to_action(observation, z), noise)
    base = D.Normal(torch.zeros(act_dim, dtype=torch.float64), 1.0).log_prob(noise).sum()
    expected = base - torch.linalg.slogdet(jacobian).logabsdet
    torch.testing.assert_close(policy.log_prob(observation, action), expected)
    recovered, _ = policy.flow_inverse(policy.normalizer(observation), policy.to_unit(action))
    torch.testing.assert_close(recovered, noise)
    # Every dimension is moved by some coupling, so the Jacobian is not the tanh's alone.
    assert (policy.masks == 0).any(0).all()


def test_realnvp_with_one_action_dimension_is_an_affine_map_before_the_tanh():
    torch.manual_seed(0)
    policy = make_realnvp_policy(OBS, _box(1, bound=1.0), num_cells=(16,), coupling_cells=(16,))
    _randomize_weights(policy, std=0.3)
    obs = policy.normalizer(torch.randn(OBS_DIM))
    pre_tanh = torch.atanh(policy.flow_forward(obs, torch.tensor([[-1.0], [0.0], [1.0]]))[0]).squeeze(-1)
    torch.testing.assert_close(pre_tanh[2] - pre_tanh[1], pre_tanh[1] - pre_tanh[0])


def test_autoregressive_density_integrates_to_one_and_closes_the_last_bin():
    torch.manual_seed(0)
    # 20 bins per dimension: the 200 midpoints of each axis fall 10 to a bin.
    policy = make_autoregressive_policy(OBS, WIDE, num_bins=20, **SMALL)
    _randomize_weights(policy, std=0.3)
    low, high = WIDE.space.low, WIDE.space.high
    n = 200
    axes = [low[i] + (high[i] - low[i]) * (torch.arange(n) + 0.5) / n for i in range(2)]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    observation = torch.randn(OBS_DIM).expand(grid.shape[0], OBS_DIM)
    with torch.no_grad():
        density = policy.log_prob(observation, grid).exp()
    cell_area = ((high - low) / n).prod()
    assert abs((density * cell_area).sum().item() - 1.0) < 1e-2
    assert density.std() > 0.1 * density.mean()  # not the uniform density by accident
    on_bounds = torch.stack([high, high, low, torch.stack([low[0], high[1]])])
    assert torch.isfinite(policy.log_prob(observation[:4], on_bounds)).all()
    assert (policy.bin_index(torch.tensor([1.0, -1.0])) == torch.tensor([19, 0])).all()
    outside = torch.tensor([[2.5, 0.5]])
    assert policy.log_prob(observation[:1], outside).item() == -math.inf


def test_autoregressive_label_smoothing_spreads_the_label_over_its_neighbours():
    torch.manual_seed(0)
    policy = make_autoregressive_policy(OBS, _box(2, 1.0), num_bins=10, **SMALL)
    assert AutoregressiveLoss(policy).label_smoothing == 2.0
    assert make_autoregressive_policy(OBS, WIDE, **SMALL).num_bins == 33
    labels = torch.tensor([0.05, -0.37, 0.999, -1.0])
    target = policy.soft_targets(labels, 0.75)  # the target of label_smoothing=0.75
    torch.testing.assert_close(target.sum(-1), torch.ones(4))
    centres = -1.0 + policy.bin_width * (torch.arange(10) + 0.5)
    # Inside the box the target's mean is the label (up to the bins' quantization).
    assert ((target[:2] * centres).sum(-1) - labels[:2]).abs().max() < 0.02
    assert (target[0] > 0.05).sum() == 3  # the label's bin and both neighbours
    assert target[2].argmax() == 9 and target[3].argmax() == 0  # renormalized on the box
    # The loss reads the option; the density itself stays the plain binned likelihood.
    observation, action = torch.randn(5, OBS_DIM), torch.rand(5, 2) * 2 - 1
    torch.manual_seed(1)
    smoothed = policy.log_prob_dequantized(observation, action, label_smoothing=2.0)
    torch.manual_seed(1)
    exact = policy.log_prob_dequantized(observation, action)
    assert not torch.allclose(smoothed, exact)
    torch.manual_seed(1)
    loss = AutoregressiveLoss(policy, label_margin=0.0)(TensorDict(
        {keys.OBSERVATION: observation, keys.EXPERT_ACTION: action}, [5]))["loss_bc"]
    torch.testing.assert_close(loss, -smoothed.mean())
    plain = policy
    obs_n = policy.normalizer(observation)
    u = policy.to_unit(action)
    torch.testing.assert_close(
        policy._log_prob_unit(obs_n, u, smoothing=1e-4), plain._log_prob_unit(obs_n, u), atol=1e-4, rtol=0
    )


def _two_modes(n: int, gen: torch.Generator) -> TensorDict:
    plus = torch.rand(n, generator=gen) < 0.7
    mode = torch.where(plus, 0.5, -0.5)[:, None].expand(n, 2)
    return TensorDict(
        {
            keys.OBSERVATION: torch.zeros(n, OBS_DIM),
            keys.EXPERT_ACTION: mode + 0.05 * torch.randn(n, 2, generator=gen),
        },
        [n],
    )


FITS = {
    "mog": (lambda: make_mog_policy(OBS, _box(2, 1.0), num_cells=(64, 64)), 300, {}),
    "autoregressive": (lambda: make_autoregressive_policy(OBS, _box(2, 1.0), num_cells=(64, 64)), 700, {}),
    "autoregressive_exact": (
        lambda: make_autoregressive_policy(OBS, _box(2, 1.0), num_cells=(64, 64)),
        700,
        {"label_smoothing": 0.0},
    ),
    "realnvp": (
        lambda: make_realnvp_policy(OBS, _box(2, 1.0), num_cells=(64, 64), coupling_cells=(64, 64)),
        500,
        {},
    ),
}


@pytest.mark.parametrize("name", list(FITS))
def test_head_fits_two_modes_with_their_weights(name):
    build, steps, loss_options = FITS[name]
    torch.manual_seed(0)
    policy = build()
    loss = make_loss(policy, **loss_options)
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(1)
    for _ in range(steps):
        out = loss(_two_modes(512, gen))
        optimizer.zero_grad()
        out["loss_bc"].backward()
        optimizer.step()
    observation = torch.zeros(OBS_DIM)
    with torch.no_grad():
        samples = policy.sample(observation, 4000)
        action = policy.act(observation)
    plus = samples.sum(-1) > 0
    assert abs(plus.float().mean().item() - 0.7) < 0.07
    torch.testing.assert_close(samples[plus].mean(0), torch.tensor([0.5, 0.5]), atol=0.1, rtol=0)
    torch.testing.assert_close(samples[~plus].mean(0), torch.tensor([-0.5, -0.5]), atol=0.1, rtol=0)
    # Off the diagonal modes: between them, or one dimension from each mode.
    assert (samples.sum(-1).abs() < 0.5).float().mean().item() < 0.1
    torch.testing.assert_close(action, torch.tensor([0.5, 0.5]), atol=0.1, rtol=0)


@pytest.mark.parametrize("name", list(FACTORIES))
@pytest.mark.parametrize("batch", [(6,), (4, 3)])
def test_shapes_and_bounds(name, batch):
    torch.manual_seed(0)
    policy = FACTORIES[name](OBS, WIDE, **SMALL)
    observation = torch.randn(*batch, OBS_DIM)
    action = WIDE.rand(batch)
    log_prob = policy.log_prob(observation, action)
    assert log_prob.shape == batch and torch.isfinite(log_prob).all()
    assert policy.sample(observation).shape == (*batch, 2)
    assert policy.sample(observation, 5).shape == (5, *batch, 2)
    assert policy.act(observation).shape == (*batch, 2)
    for interaction in (InteractionType.DETERMINISTIC, InteractionType.RANDOM):
        with set_interaction_type(interaction):
            out = policy(TensorDict({keys.OBSERVATION: observation}, batch)).get(keys.ACTION)
        assert out.shape == (*batch, 2)
        assert (out >= WIDE.space.low).all() and (out <= WIDE.space.high).all()


@pytest.mark.parametrize("name", list(FACTORIES))
def test_one_dimensional_action(name):
    torch.manual_seed(0)
    action_spec = _box(1)
    policy = FACTORIES[name](OBS, action_spec, **SMALL)
    observation = torch.randn(5, OBS_DIM)
    assert policy.log_prob(observation, action_spec.rand((5,))).shape == (5,)
    assert policy.sample(observation, 3).shape == (3, 5, 1)


@pytest.mark.parametrize(
    ("name", "policy_class", "loss_class"),
    [
        ("mog", MixtureOfGaussiansPolicy, MoGLoss),
        ("autoregressive", AutoregressivePolicy, AutoregressiveLoss),
        ("realnvp", RealNVPPolicy, RealNVPLoss),
    ],
)
def test_make_loss_picks_the_head_loss(name, policy_class, loss_class):
    torch.manual_seed(0)
    policy = FACTORIES[name](OBS, WIDE, **SMALL)
    assert isinstance(policy, policy_class)
    loss = make_loss(policy)
    assert type(loss) is loss_class
    # Labels on the bounds, as a bang-bang expert gives them.
    labels = torch.stack([WIDE.space.low, WIDE.space.high, WIDE.space.low])
    out = loss(TensorDict({keys.OBSERVATION: torch.randn(3, OBS_DIM), keys.EXPERT_ACTION: labels}, [3]))
    assert torch.isfinite(out["loss_bc"]) and torch.isfinite(out["action_error"])
    out["loss_bc"].backward()
    assert all(torch.isfinite(p.grad).all() for p in policy.parameters() if p.grad is not None)


@pytest.mark.parametrize(
    ("factory", "options", "message"),
    [
        (make_mog_policy, {"num_components": 0}, "num_components"),
        (make_mog_policy, {"scale_lb": 0.0}, "scale_lb"),
        (make_mog_policy, {"activation": "swish"}, "activation"),
        (make_autoregressive_policy, {"num_bins": 0}, "num_bins"),
        (make_autoregressive_policy, {"num_action_samples": 0}, "num_action_samples"),
        (make_autoregressive_policy, {"activation": "swish"}, "activation"),
        (make_realnvp_policy, {"num_couplings": 0}, "num_couplings"),
        (make_realnvp_policy, {"num_couplings": 1}, "num_couplings"),
        (make_realnvp_policy, {"max_log_scale": 0.0}, "max_log_scale"),
        (make_realnvp_policy, {"num_cells": ()}, "num_cells"),
        (make_realnvp_policy, {"activation": "swish"}, "activation"),
    ],
)
def test_bad_options_raise(factory, options, message):
    with pytest.raises(ValueError, match=message):
        factory(OBS, WIDE, **{**SMALL, **options})



def test_autoregressive_loss_refuses_a_negative_smoothing():
    policy = make_autoregressive_policy(OBS, WIDE, **SMALL)
    with pytest.raises(ValueError, match="label_smoothing"):
        AutoregressiveLoss(policy, label_smoothing=-1.0)
