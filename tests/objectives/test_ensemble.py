"""The ensemble's loss as one vmapped call against its members' losses one after the other, and its training."""

from __future__ import annotations

import copy

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.objectives import EnsembleBCLoss, build_learner, make_loss
from torchrl_il.policies import EnsemblePolicy, make_policy
from torchrl_il.trainers import BCTrainer, LossData, make_replay_buffer
from tests.policies.test_ensemble import ACT, HEADS, OBS, episodes, fitted_members


@pytest.mark.parametrize("angles", ["raw", "sincos"])
@pytest.mark.parametrize("head", list(HEADS))
def test_vmapped_loss_and_gradients_are_the_members_one_by_one(head, angles):
    members = fitted_members(head, angles)
    loss = make_loss(EnsemblePolicy(members, action_spec=ACT))
    assert isinstance(loss, EnsembleBCLoss)
    batch = LossData.of(loss).prepared(episodes(32)).select(*loss.in_keys, strict=False)
    params = list(loss.parameters())
    assert len(params) == sum(len(list(m.parameters())) for m in members)  # the members' own, nothing stacked

    out = loss(batch)
    grads = torch.autograd.grad(out["loss_bc"], params)
    one_by_one = [member_loss(batch) for member_loss in loss.member_losses]
    expected = torch.stack([o["loss_bc"] for o in one_by_one]).sum()
    expected_grads = torch.autograd.grad(expected, params, retain_graph=True)

    assert loss.vectorized and not loss._together.fused  # losses are vmapped, with or without gradients
    torch.testing.assert_close(out["loss_bc"], expected)
    torch.testing.assert_close(out["action_error"], torch.stack([o["action_error"] for o in one_by_one]).mean())
    for grad, reference in zip(grads, expected_grads):
        torch.testing.assert_close(grad, reference)
    # Each member's gradient is its own loss's gradient, reaching that member's parameters.
    start = 0
    for member, member_out in zip(members, one_by_one):
        own = list(member.parameters())
        member_grads = torch.autograd.grad(member_out["loss_bc"], own)
        for grad, reference in zip(grads[start:start + len(own)], member_grads):
            torch.testing.assert_close(grad, reference)
            assert grad.abs().sum() > 0
        start += len(own)
    unvectorized = EnsembleBCLoss(loss.actor_network, list(loss.member_losses), vectorize=False)
    torch.testing.assert_close(unvectorized(batch)["loss_bc"], expected)


def test_losses_that_draw_random_numbers_are_found_without_drawing():
    torch.manual_seed(0)
    loss = make_loss(EnsemblePolicy([make_policy("cvae", OBS, ACT, num_cells=[8]) for _ in range(2)],
                                    action_spec=ACT))
    batch = episodes(4).select(*loss.in_keys, strict=False)
    state = torch.get_rng_state()
    assert not loss.check_vectorized(batch)
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.isfinite(loss(batch)["loss_bc"])  # one after the other


def _learner(head: str):
    cfg = OmegaConf.create({"env": {"name": "reacher_easy"}, "backbone": {"name": "mlp", "angles": "sincos"},
                            "policy": {"_target_": HEADS[head], "name": head, "num_cells": [32]},
                            "loss": {"label_margin": 1e-3, "action_dropout": 0.0}})
    torch.manual_seed(0)
    return build_learner(cfg, OBS, ACT, ensemble_size=3)


def _imitation_data(n: int, seed: int):
    """Labels a smooth function of the observation, so that every member can fit them."""
    data = episodes(n, seed=seed)
    weights = torch.linspace(-1.0, 1.0, 12).reshape(6, 2)
    data.set(keys.EXPERT_ACTION, 0.9 * torch.tanh(data.get(keys.OBSERVATION) @ weights))
    return data


@pytest.mark.parametrize("head", list(HEADS))
def test_an_ensemble_trains_through_the_trainer(head):
    policy, loss = _learner(head)
    trainer = BCTrainer(loss, make_replay_buffer(_imitation_data(512, 0), loss, batch_size=64),
                        val_data=_imitation_data(128, 1), progress=False, generator=torch.Generator().manual_seed(0))
    assert loss.vectorized  # settled on the training data, before the first step
    assert {id(p) for p in trainer.optimizer.param_groups[0]["params"]} == {id(p) for p in policy.parameters()}
    before = copy.deepcopy(policy.state_dict())
    trainer.validation_loss()
    error_before = trainer.val_action_error
    trainer.train(300)
    assert trainer.val_action_error < 0.5 * error_before
    for name, value in policy.state_dict().items():
        if name.endswith(".weight"):
            assert not torch.equal(value, before[name]), f"{name} was not trained"


@pytest.mark.slow
def test_the_compiled_step_trains_the_vmapped_ensemble():
    _, loss = _learner("gaussian")
    eager_loss = copy.deepcopy(loss)

    def trainer(loss, **options):
        return BCTrainer(loss, make_replay_buffer(_imitation_data(256, 0), loss, batch_size=64), progress=False,
                         generator=torch.Generator().manual_seed(3), **options)

    compiled, eager = trainer(loss, compile=True), trainer(eager_loss)
    first, first_eager = compiled.train(1), eager.train(1)
    assert compiled._step._compiled is not None and compiled._step._compiled_once  # the whole step compiled
    assert loss.vectorized
    assert first["train/loss_bc"] == pytest.approx(first_eager["train/loss_bc"], rel=1e-5)
    compiled.train(5)
    eager.train(5)
    for p, q in zip(loss.parameters(), eager_loss.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_the_fused_acting_sees_the_compiled_steps():
    # The compiled step writes the parameters inside its graph, without optimizer.step().
    cfg = OmegaConf.create({"env": {"name": "reacher_easy"}, "backbone": {"name": "mlp", "angles": "raw"},
                            "policy": {"_target_": HEADS["deterministic"], "name": "deterministic", "num_cells": [32]},
                            "loss": {"label_margin": 1e-3, "action_dropout": 0.0}})
    torch.manual_seed(0)
    policy, loss = build_learner(cfg, OBS, ACT, ensemble_size=3)
    trainer = BCTrainer(loss, make_replay_buffer(_imitation_data(256, 0), loss, batch_size=64), progress=False,
                        generator=torch.Generator().manual_seed(3), compile=True)
    td = TensorDict({keys.OBSERVATION: torch.randn(10, 6)}, [10])
    with torch.no_grad():
        before = policy.member_actions(td)
    trainer.train(3)
    assert trainer._step._compiled_once and policy._together.fused
    with torch.no_grad():
        after = policy.member_actions(td)
        vmapped = policy._together._vmapped(td, lambda out: (out.get(keys.ACTION),))[0]
    assert not torch.equal(after, before)
    assert torch.equal(after, vmapped)
