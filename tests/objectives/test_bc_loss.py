"""Tests of the behavioral cloning loss and of the trainer's fast paths around it."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.modules import TanhNormal

from torchrl_il.algorithms import BCTrainer
from torchrl_il.algorithms import bc as bc_trainer_module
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
    actor = _gaussian(act_dim)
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


def _trainer(loss: BehaviorCloningLoss, data: TensorDict, **options) -> BCTrainer:
    gen = torch.Generator().manual_seed(3)
    return BCTrainer(loss, data, batch_size=64, progress=False, generator=gen, **options)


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

    monkeypatch.setattr(bc_trainer_module.torch, "compile", broken_compile)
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
    assert compiled._compiled is not None and compiled._compiled_once  # the whole step compiled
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
    from torchrl.data import Bounded, Unbounded

    from torchrl_il.objectives import make_loss
    from torchrl_il.policies.multimodal import make_mog_policy

    data = _data(512, 2)
    loss = make_loss(make_mog_policy(Unbounded(shape=(data["observation"].shape[-1],)), Bounded(-1, 1, shape=(2,))))
    trainer = _trainer(loss, data, compile=True)
    with pytest.warns(UserWarning, match="compiling the loss alone"):
        metrics = trainer.train(3)
    assert trainer._compiled is None and trainer._compiled_loss is not None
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
