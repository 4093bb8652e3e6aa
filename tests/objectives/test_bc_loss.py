"""Tests of the behavioral cloning loss and of the trainer's fast paths around it."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.modules import TanhNormal

from torchrl_il.objectives import BehaviorCloningLoss
from torchrl_il.objectives.bc import tanh_normal_log_prob
from torchrl_il.policies import make_deterministic_policy, make_gaussian_policy

OBS_DIM = 5


def _data(n: int, act_dim: int, low: float = -1.0, high: float = 1.0, seed: int = 0) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    action = low + (high - low) * torch.rand(n, act_dim, generator=gen)
    # A bang-bang expert: a third of the labels exactly on a bound.
    on_bound = torch.rand(n, act_dim, generator=gen) < 1 / 3
    action = torch.where(on_bound, torch.where(action > (low + high) / 2, high, low), action)
    return TensorDict(
        {"observation": torch.randn(n, OBS_DIM, generator=gen), "expert_action": action}, [n]
    )


def _gaussian(act_dim: int, low: float = -1.0, high: float = 1.0):
    torch.manual_seed(0)
    return make_gaussian_policy(Unbounded(shape=(OBS_DIM,)), Bounded(low, high, shape=(act_dim,)))


def _no_distribution(*args, **kwargs):
    raise AssertionError("the direct path must not build the actor's distribution")


@pytest.mark.parametrize(
    ("low", "high"),
    [(-1.0, 1.0), (-2.0, 0.5), (torch.tensor([-1.0, 0.0, -3.0]), torch.tensor([1.0, 2.0, -1.0]))],
)
def test_tanh_normal_log_prob_matches_distribution(low, high):
    gen = torch.Generator().manual_seed(1)
    loc = 3 * torch.randn(64, 3, generator=gen)
    scale = torch.rand(64, 3, generator=gen) + 1e-2
    low_t, high_t = torch.as_tensor(low).expand(3), torch.as_tensor(high).expand(3)
    value = low_t + (high_t - low_t) * (0.001 + 0.998 * torch.rand(64, 3, generator=gen))
    reference = TanhNormal(loc, scale, low=low_t, high=high_t, safe_tanh=False).log_prob(value)
    closed_form = tanh_normal_log_prob(value, loc, scale, low_t, high_t)
    assert closed_form.shape == (64,)
    torch.testing.assert_close(closed_form, reference, rtol=1e-5, atol=1e-4)
    if not torch.is_tensor(low):
        torch.testing.assert_close(tanh_normal_log_prob(value, loc, scale, low, high), reference,
                                   rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize(("act_dim", "low", "high"), [(1, -1.0, 1.0), (3, -2.0, 0.5)])
@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
def test_gaussian_loss_equals_distribution_nll(act_dim, low, high, reduction):
    actor = _gaussian(act_dim, low, high)
    data = _data(128, act_dim, low, high)
    direct = BehaviorCloningLoss(actor, reduction=reduction)
    reference = BehaviorCloningLoss(actor, reduction=reduction, direct=False)
    expected = reference(data)
    actor.get_dist = _no_distribution
    out = direct(data)
    torch.testing.assert_close(out["loss_bc"], expected["loss_bc"], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["action_error"], expected["action_error"], rtol=1e-5, atol=1e-6)


def test_reference_nll_is_tanh_normal_log_prob():
    actor = _gaussian(2)
    data = _data(64, 2)
    loss = BehaviorCloningLoss(actor, reduction="none", direct=False, label_margin=1e-3)(data)
    params = actor(data.copy())
    label = data["expert_action"].clamp(-1 + 1e-3, 1 - 1e-3)
    dist = TanhNormal(params["loc"], params["scale"], low=-1.0, high=1.0, safe_tanh=False)
    torch.testing.assert_close(loss["loss_bc"], -dist.log_prob(label), rtol=1e-5, atol=1e-5)


def test_deterministic_loss_is_squared_error():
    torch.manual_seed(0)
    actor = make_deterministic_policy(Unbounded(shape=(OBS_DIM,)), Bounded(-1, 1, shape=(2,)))
    data = _data(64, 2)
    prediction = actor(data.copy())["action"]
    expected = (prediction - data["expert_action"]).pow(2).sum(-1).mean()
    for direct in (True, False):
        out = BehaviorCloningLoss(actor, direct=direct)(data)
        torch.testing.assert_close(out["loss_bc"], expected)
        torch.testing.assert_close(
            out["action_error"], (prediction - data["expert_action"]).abs().mean()
        )


@pytest.mark.parametrize("direct", [True, False])
def test_labels_on_bounds_give_a_finite_bounded_loss(direct):
    act_dim, margin = 2, 1e-3
    torch.manual_seed(0)  # the scale's floor of softplus alone: bounded at 1e-4, not the default 0.3
    actor = make_gaussian_policy(Unbounded(shape=(OBS_DIM,)), Bounded(-1.0, 1.0, shape=(act_dim,)), scale_lb=1e-4)
    data = _data(64, act_dim)
    data["expert_action"] = torch.ones(64, act_dim)
    # Drive the policy to the most likely output for the bound label: the mode on
    # the shrunk label and the smallest scale the head can produce.
    last = actor.module[0].module[0][-1][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias[:act_dim] = math.atanh(1 - margin)
        last.bias[act_dim:] = -50.0
    loss = BehaviorCloningLoss(actor, label_margin=margin, direct=direct)(data)["loss_bc"]
    assert torch.isfinite(loss)
    # The density's supremum at the shrunk label: scale at its floor (softplus's
    # minimum 0.01 plus nothing), Jacobian of tanh at 1 - margin. Without the shrink a
    # float32 label at the bound gives an unbounded (here non-finite) likelihood.
    floor = act_dim * (math.log(0.01) + 0.5 * math.log(2 * math.pi) + math.log(1 - (1 - margin) ** 2))
    assert floor - 1e-3 <= loss.item() < floor + 0.1
    unshrunk = BehaviorCloningLoss(actor, label_margin=0.0, direct=direct)(data)["loss_bc"]
    assert not torch.isfinite(unshrunk)


def test_gradient_reaches_every_actor_parameter():
    actor = _gaussian(2)
    loss = BehaviorCloningLoss(actor)(_data(128, 2))["loss_bc"]
    loss.backward()
    for name, param in actor.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all() and param.grad.abs().sum() > 0, name
