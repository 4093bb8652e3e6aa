"""The fast paths of training against the TorchRL and PyTorch pieces they stand in for.

The compiled whole step against ``loss.backward()`` and ``torch.optim.Adam``, the Adam
update against ``torch.optim.Adam.step``, the closed-form tanh-Normal head against the
actor's own ``TanhNormal`` (log-probability and mode).
"""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded

from torchrl_il.objectives import BehaviorCloningLoss, make_loss
from torchrl_il.policies import make_deterministic_policy
from torchrl_il.policies.multimodal import make_mog_policy
from torchrl_il.trainers import BCTrainer, make_replay_buffer
from torchrl_il.trainers import fast_paths
from torchrl_il.trainers.fast_paths import adam_update_, deterministic_action_fn, tanh_normal_parts, tanh_normal_log_prob
from tests.objectives.test_bc_loss import OBS_DIM, _data, _gaussian


def _trainer(loss: BehaviorCloningLoss, data: TensorDict, **options) -> BCTrainer:
    gen = torch.Generator().manual_seed(3)
    return BCTrainer(loss, make_replay_buffer(data, loss, batch_size=64), progress=False, generator=gen, **options)


def test_every_step_is_an_adam_step_on_every_parameter():
    loss = BehaviorCloningLoss(_gaussian(1))
    trainer = _trainer(loss, _data(512, 1))
    before = {k: v.clone() for k, v in loss.actor_network.named_parameters()}
    trainer.train(1)
    # Adam's first step moves every coordinate with a non-zero gradient by about lr.
    for name, param in loss.actor_network.named_parameters():
        change = (param.detach() - before[name]).abs()
        assert change.max().item() == pytest.approx(trainer.optimizer.param_groups[0]["lr"], rel=1e-3), name
    assert int(trainer.optimizer.state[next(loss.parameters())]["step"]) == 1


def test_failed_compilation_falls_back_to_eager(monkeypatch):
    def broken_compile(fn, **kwargs):
        def run(*args, **kw):
            raise RuntimeError("no compiler here")

        return run

    monkeypatch.setattr(fast_paths.torch, "compile", broken_compile)
    data = _data(512, 1)
    loss = BehaviorCloningLoss(_gaussian(1))
    eager_loss = copy.deepcopy(loss)
    trainer = _trainer(loss, data, compile=True)
    with pytest.warns(UserWarning, match="torch.compile failed"):
        metrics = trainer.train(3)
    expected = _trainer(eager_loss, data).train(3)
    assert metrics["train/loss_bc"] == pytest.approx(expected["train/loss_bc"], rel=1e-6)
    for p, q in zip(loss.parameters(), eager_loss.parameters()):
        torch.testing.assert_close(p, q)


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_compiled_training_matches_eager(precision):
    data = _data(1024, 2)
    loss = BehaviorCloningLoss(_gaussian(2))
    eager_loss = copy.deepcopy(loss)
    compiled = _trainer(loss, data, compile=True, matmul_precision=precision)
    eager = _trainer(eager_loss, data)
    # The first step's loss is scored before any update, on the same minibatch.
    first, first_eager = compiled.train(1), eager.train(1)
    rel = 1e-5 if precision == "float32" else 2e-2
    assert first["train/loss_bc"] == pytest.approx(first_eager["train/loss_bc"], rel=rel)
    if precision == "float32":
        compiled.train(5)
        eager.train(5)
        for p, q in zip(loss.parameters(), eager_loss.parameters()):
            torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_compiled_step_keeps_adams_state_and_resumes_from_a_checkpoint(tmp_path):
    data = _data(1024, 2)
    loss = BehaviorCloningLoss(_gaussian(2))
    eager_loss = copy.deepcopy(loss)
    compiled = _trainer(loss, data, compile=True)
    eager = _trainer(eager_loss, data)
    compiled.train(4)
    eager.train(4)
    assert compiled._step._compiled is not None and compiled._step._compiled_once  # the whole step compiled
    for p, q in zip(loss.parameters(), eager_loss.parameters()):
        state, expected = compiled.optimizer.state[p], eager.optimizer.state[q]
        assert int(state["step"]) == int(expected["step"]) == 4
        torch.testing.assert_close(state["exp_avg"], expected["exp_avg"], rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(state["exp_avg_sq"], expected["exp_avg_sq"], rtol=1e-4, atol=1e-9)
    # A checkpoint of the compiled trainer is torch.optim.Adam's: an eager trainer
    # resumes from it, and a compiled one resumes from the eager one's.
    compiled.save(tmp_path / "compiled.pt")
    eager.save(tmp_path / "eager.pt")
    resumed_eager = _trainer(copy.deepcopy(eager_loss), data)
    resumed_eager.load_state_dict(torch.load(tmp_path / "compiled.pt", weights_only=True))
    resumed_compiled = _trainer(copy.deepcopy(loss), data, compile=True)
    resumed_compiled.load_state_dict(torch.load(tmp_path / "eager.pt", weights_only=True))
    for trainer in (resumed_eager, resumed_compiled):
        trainer.generator.manual_seed(11)
        trainer.train(3)
        assert trainer.step == 7
    for p, q in zip(resumed_eager.loss_module.parameters(), resumed_compiled.loss_module.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
    assert int(resumed_compiled.optimizer.state[next(resumed_compiled.loss_module.parameters())]["step"]) == 7


@pytest.mark.slow
def test_losses_that_cannot_compile_whole_fall_back_to_a_compiled_loss():
    data = _data(512, 2)
    loss = make_loss(make_mog_policy(Unbounded(shape=(data["observation"].shape[-1],)), Bounded(-1, 1, shape=(2,))))
    trainer = _trainer(loss, data, compile=True)
    with pytest.warns(UserWarning, match="compiling the loss alone"):
        metrics = trainer.train(3)
    assert trainer._step._compiled is None and trainer._step._compiled_loss is not None
    assert math.isfinite(metrics["train/loss_bc"])


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_grad_clip_bounds_the_step_and_matches_torch_clip(compiled):
    data = _data(512, 1)
    loss = BehaviorCloningLoss(_gaussian(1))
    trainer = _trainer(loss, data, grad_clip=1e-3, compile=compiled)
    reference = copy.deepcopy(loss)  # with the input statistics the trainer fitted
    trainer.train(1)
    # The same first step by hand: the loss on the same minibatch, torch's clipping, Adam.
    gen = torch.Generator().manual_seed(3)
    index = torch.randint(data.shape[0], (64,), generator=gen)
    optimizer = torch.optim.Adam(reference.parameters(), lr=trainer.optimizer.param_groups[0]["lr"])
    out = reference(data[index])
    out["loss_bc"].backward()
    norm = torch.nn.utils.clip_grad_norm_(list(reference.parameters()), 1e-3)
    assert norm > 1e-3  # the clip is active
    exp_avg = {name: 0.1 * p.grad for name, p in reference.named_parameters()}
    optimizer.step()
    for (name, p), q in zip(reference.named_parameters(), loss.parameters()):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(trainer.optimizer.state[q]["exp_avg"], exp_avg[name], rtol=1e-4, atol=1e-9)
    with pytest.raises(ValueError, match="grad_clip must be non-negative"):
        _trainer(loss, data, grad_clip=-1.0)


def test_adam_update_is_torch_adam_step():
    torch.manual_seed(0)
    params = [torch.randn(4, 3), torch.randn(3)]
    reference = [p.clone().requires_grad_() for p in params]
    optimizer = torch.optim.Adam(reference, lr=3e-3, betas=(0.8, 0.99), eps=1e-6)
    state = [(torch.zeros_like(p), torch.zeros_like(p), torch.tensor(0.0)) for p in params]
    for _ in range(5):
        grads = [torch.randn_like(p) for p in params]
        for p, g in zip(reference, grads):
            p.grad = g.clone()
        optimizer.step()
        adam_update_(params, grads, *zip(*state), lr=3e-3, betas=(0.8, 0.99), eps=1e-6)
    for p, q, (exp_avg, exp_avg_sq, step) in zip(params, reference, state):
        torch.testing.assert_close(p, q.detach())
        torch.testing.assert_close(exp_avg, optimizer.state[q]["exp_avg"])
        torch.testing.assert_close(exp_avg_sq, optimizer.state[q]["exp_avg_sq"])
        assert int(step) == int(optimizer.state[q]["step"]) == 5


@pytest.mark.parametrize(("low", "high"), [(-1.0, 1.0), (-2.0, 0.5)])
def test_tanh_normal_parts_is_the_actors_tanh_normal(low, high):
    actor = _gaussian(2, low, high)
    net, in_key, dist_low, dist_high = tanh_normal_parts(actor)
    data = _data(64, 2, low, high)
    dist = actor.get_dist(data.copy())
    loc, scale = net(data.get(in_key))[:2]
    inside = fast_paths_inside(data["expert_action"], low, high)
    torch.testing.assert_close(tanh_normal_log_prob(inside, loc, scale, dist_low, dist_high),
                               dist.log_prob(inside), rtol=1e-5, atol=1e-4)
    key, mode = deterministic_action_fn(actor)
    torch.testing.assert_close(mode(data.get(key)), dist.deterministic_sample)


def test_deterministic_policy_fast_path_is_its_module():
    torch.manual_seed(0)
    policy = make_deterministic_policy(Unbounded(shape=(OBS_DIM,)), Bounded(-1, 1, shape=(2,)))
    data = _data(16, 2)
    key, act = deterministic_action_fn(policy)
    torch.testing.assert_close(act(data.get(key)), policy(data.copy())["action"])


def fast_paths_inside(action: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Labels moved inside the bounds, where the tanh-Normal density is finite."""
    inset = 1e-3 * (high - low) / 2
    return action.clamp(low + inset, high - inset)
