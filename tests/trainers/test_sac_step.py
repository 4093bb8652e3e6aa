"""The compiled SAC update equals TorchRL's eager one: SACLoss, torch.optim.Adam, SoftUpdate."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from torchrl_il import keys
from torchrl_il.trainers.sac import make_sac_actor, make_sac_qvalue
from torchrl_il.trainers.sac_step import CompiledSACStep, sac_step_unsupported

OBS, ACT, BATCH = 5, 2, 64


def _agent(seed=0):
    torch.manual_seed(seed)
    spec = Bounded(-2.0, 2.0, shape=(ACT,))  # non-unit bounds: the affine part of the squashing counts
    loss = SACLoss(make_sac_actor(OBS, spec, (32, 32)), make_sac_qvalue(OBS, ACT, (32, 32)), num_qvalue_nets=2,
                   loss_function="l2", alpha_init=0.1, action_spec=spec)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    optimizer = torch.optim.Adam([
        {"params": list(loss.actor_network_params.flatten_keys().values())},
        {"params": list(loss.qvalue_network_params.flatten_keys().values())},
        {"params": [loss.log_alpha]},
    ], lr=1e-3)
    return loss, optimizer, SoftUpdate(loss, tau=0.05)


def _batch(seed=1):
    gen = torch.Generator().manual_seed(seed)
    terminated = torch.rand(BATCH, 1, generator=gen) < 0.2
    return TensorDict({
        keys.OBSERVATION: torch.randn(BATCH, OBS, generator=gen),
        keys.ACTION: torch.rand(BATCH, ACT, generator=gen) * 3.8 - 1.9,
        keys.NEXT: {keys.OBSERVATION: torch.randn(BATCH, OBS, generator=gen),
                    keys.REWARD: torch.randn(BATCH, 1, generator=gen),
                    keys.TERMINATED: terminated, keys.DONE: terminated},
    }, [BATCH])


def _eager_update(loss, optimizer, updater, batch):
    out = loss(batch.clone())
    optimizer.zero_grad(set_to_none=True)
    (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
    optimizer.step()
    updater.step()
    return out


def _state(loss, optimizer):
    params = {k: v.detach().clone() for k, v in loss.state_dict().items()}
    moments = [(s["exp_avg"].clone(), s["exp_avg_sq"].clone(), float(s["step"])) for s in optimizer.state.values()]
    return params, moments


def _assert_same(eager, fast):
    (p1, m1), (p2, m2) = eager, fast
    assert p1.keys() == p2.keys()
    for name in p1:
        torch.testing.assert_close(p2[name], p1[name], rtol=1e-4, atol=1e-5, msg=name)
    assert len(m1) == len(m2)
    for (a1, s1, n1), (a2, s2, n2) in zip(m1, m2):
        torch.testing.assert_close(a2, a1, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(s2, s1, rtol=1e-4, atol=1e-9)
        assert n1 == n2


@pytest.mark.parametrize("compiled", [False, True])
def test_one_fast_update_equals_one_eager_update(compiled):
    # Compiled random draws match eager ones only with inductor's fallback to aten's RNG.
    import torch._inductor.config as inductor_config

    with inductor_config.patch(fallback_random=True):
        _check_fast_equals_eager(compiled)


def _check_fast_equals_eager(compiled):
    loss, optimizer, updater = _agent()
    fast_loss, fast_optimizer, fast_updater = _agent()  # the same seed: the same initial weights
    step = CompiledSACStep(fast_loss, fast_optimizer, fast_updater, compile=compiled)
    before = {k: v.clone() for k, v in loss.state_dict().items()}
    for update in range(2):  # the second update reads the moments the first wrote
        batch = _batch(update)
        torch.manual_seed(10 + update)
        eager = _eager_update(loss, optimizer, updater, batch)
        torch.manual_seed(10 + update)
        fast = step(batch)
        assert fast is not None and bool(fast["finite"])
        for name in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
            torch.testing.assert_close(fast[name], eager[name].detach(), rtol=1e-4, atol=1e-5, msg=name)
        _assert_same(_state(loss, optimizer), _state(fast_loss, fast_optimizer))
    # The update moved every kind of weight: the test compares something.
    after = loss.state_dict()
    for part in ("actor_network_params", "qvalue_network_params", "target_qvalue_network_params", "log_alpha"):
        names = [k for k in after if k.startswith(part)]
        assert names and any(not torch.equal(after[k], before[k]) for k in names), part


def test_a_nonfinite_update_writes_nothing():
    loss, optimizer, updater = _agent()
    step = CompiledSACStep(loss, optimizer, updater, compile=False)
    step(_batch(0))
    params, moments = _state(loss, optimizer)
    batch = _batch(1)
    batch[keys.NEXT, keys.REWARD][3] = float("nan")
    out = step(batch)
    assert not bool(out["finite"]) and not bool(torch.isfinite(out["loss_qvalue"]))
    _assert_same((params, moments), _state(loss, optimizer))


def test_unsupported_forms_are_named():
    loss, optimizer, updater = _agent()
    assert sac_step_unsupported(loss, optimizer, updater) is None
    sgd = torch.optim.SGD(loss.parameters(), lr=0.1)
    assert sac_step_unsupported(loss, sgd, updater) == "the optimizer is not plain torch.optim.Adam"
    with pytest.raises(ValueError, match="CompiledSACStep cannot compute this update: the optimizer"):
        CompiledSACStep(loss, sgd, updater)


@pytest.mark.slow
def test_the_trainer_updates_through_the_compiled_step(tmp_path):
    from torchrl_il.loggers import MetricLogger
    from torchrl_il.trainers import SACSettings, SoftActorCritic

    settings = SACSettings(total_steps=96, init_random_steps=32, num_envs=2, frames_per_batch=32, batch_size=32,
                           num_cells=[32, 32], eval_every=0, checkpoint_every=0, progress=False, compile=True)
    trainer = SoftActorCritic("pendulum_swingup", settings, tmp_path, MetricLogger(None))
    before = {k: v.clone() for k, v in trainer.loss.state_dict().items()}
    assert trainer.train()["updates"] == 96 - 32
    assert trainer.compiled_step is not None and trainer.compiled_step._compiled_once  # no eager fallback
    after = trainer.loss.state_dict()
    assert all(not torch.equal(after[k], before[k]) for k in before if k.startswith("qvalue_network_params"))
    assert int(next(iter(trainer.optimizer.state.values()))["step"]) == 96 - 32
