import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_il import keys
from torchrl_il.collectors import collect_demonstrations
from torchrl_il.data import split_by_episode
from torchrl_il.envs import make_env
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import make_expert
from torchrl_il.objectives import BehaviorCloningLoss
from torchrl_il.policies import UniformRandomPolicy, make_policy
from torchrl_il.runs import DivergenceError
from torchrl_il.trainers import BCTrainer, make_replay_buffer

TASK = "cartpole_balance"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def setup():
    env = make_env(TASK)
    expert = make_expert(TASK, action_spec=env.action_spec)
    demos = collect_demonstrations(TASK, expert, 6, seed=500, num_envs=6)
    return env, expert, demos


def _trainer(env, data, val=None, policy_options=None, batch_size=256, **kwargs):
    torch.manual_seed(0)
    policy = make_policy("gaussian", env.observation_spec[keys.OBSERVATION], env.action_spec,
                         **(policy_options or {}))
    loss = BehaviorCloningLoss(policy)
    buffer = make_replay_buffer(data, loss, batch_size=batch_size)
    return policy, BCTrainer(loss, buffer, val_data=val, progress=False, **kwargs)


def test_bc_learns_far_above_random(setup):
    env, expert, demos = setup
    train, _ = split_by_episode(demos, 1)
    # The BC-against-demonstrations preset's head (GELU, scale bounded below by 0.3) on
    # five training demonstrations, where it reaches the expert's return
    # (docs/results.md#bc-demos); from three, with the defaults, the outcome varied
    # between machines.
    policy, trainer = _trainer(env, train, policy_options={"scale_lb": 0.3, "activation": "gelu"})
    trainer.train(1500)
    learner = evaluate(policy, TASK, episodes=4, seed=0, expert=expert)
    rand = evaluate(UniformRandomPolicy(env.action_spec, seed=0), TASK, episodes=4, seed=0)
    expert_ret = evaluate(make_expert(TASK, action_spec=env.action_spec, action_key=keys.ACTION),
                          TASK, episodes=4, seed=0)
    normalized = (learner.return_mean - rand.return_mean) / (expert_ret.return_mean - rand.return_mean)
    assert normalized > 0.8, (learner.return_mean, rand.return_mean, expert_ret.return_mean)
    assert learner.disagreement_rate < 0.5


def test_validation_loss_falls_and_checkpoint_roundtrips(setup, tmp_path):
    env, _, demos = setup
    train, val = split_by_episode(demos, 1)
    policy, trainer = _trainer(env, train, val=val, checkpoint_path=tmp_path / "ckpt.pt")
    before = trainer.validation_loss()
    metrics = trainer.train(300)
    assert metrics["train/val_loss"] < before - 0.5
    state = torch.load(tmp_path / "ckpt.pt", weights_only=True)
    assert state["step"] == 300
    meta = json.loads((tmp_path / "ckpt.json").read_text())
    assert (meta["kind"], meta["step"], meta["transitions"]) == ("bc", 300, train.shape[0])
    policy2, trainer2 = _trainer(env, train, val=val)
    trainer2.load_state_dict(state)
    assert trainer2.step == 300
    for a, b in zip(policy.parameters(), policy2.parameters()):
        torch.testing.assert_close(a, b)
    assert trainer2.validation_loss() == pytest.approx(metrics["train/val_loss"], rel=1e-5)


def test_bad_arguments(setup):
    env, _, demos = setup
    with pytest.raises(ValueError, match="batch_size must be at least 1"):
        _trainer(env, demos.data, batch_size=0)
    _, trainer = _trainer(env, demos.data)
    with pytest.raises(ValueError, match="steps must be non-negative"):
        trainer.train(-1)


def test_divergence_stops_training_and_saves_nothing(setup, tmp_path):
    env, _, demos = setup
    checkpoint = tmp_path / "ckpt.pt"
    checkpoint.write_bytes(b"the last good checkpoint")
    _, trainer = _trainer(env, demos.data, lr=1e6, checkpoint_path=checkpoint)
    with pytest.raises(DivergenceError) as err:
        trainer.train(250)
    message = str(err.value)
    assert message.startswith("training diverged at gradient step ")
    step = int(message.split("gradient step ")[1].split(":")[0])
    # Found at the first check (100 steps): the step named is the first non-finite one.
    assert 1 < step <= 100 and trainer.step == 100
    assert message.endswith(" (train.lr=1000000.0 may be too high)") and ": loss_bc is " in message
    assert "\n" not in message
    assert checkpoint.read_bytes() == b"the last good checkpoint"


def test_non_finite_parameters_are_never_saved(setup, tmp_path):
    env, _, demos = setup
    policy, trainer = _trainer(env, demos.data, checkpoint_path=tmp_path / "ckpt.pt")
    trainer.train(5)
    good = (tmp_path / "ckpt.pt").read_bytes()
    with torch.no_grad():
        next(policy.parameters()).view(-1)[0] = float("nan")
    with pytest.raises(DivergenceError, match=r"parameter .* is not finite at gradient step 5; .* not saved"):
        trainer.save(tmp_path / "ckpt.pt")
    with pytest.raises(DivergenceError, match=r"training diverged by gradient step 5: parameter .* is not finite"):
        trainer.train(0)
    assert (tmp_path / "ckpt.pt").read_bytes() == good


def test_a_finite_run_is_unchanged_by_the_checks(setup):
    env, _, demos = setup
    # The same seed and data: 150 steps with the checks (train) and without (bare updates)
    # end on the same weights.
    _, a = _trainer(env, demos.data, generator=torch.Generator().manual_seed(1))
    _, b = _trainer(env, demos.data, generator=torch.Generator().manual_seed(1))
    a.train(150)
    for _ in range(150):
        b._update()
    for pa, pb in zip(a.loss_module.parameters(), b.loss_module.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


@pytest.mark.slow
def test_train_script_with_a_huge_learning_rate_exits_in_one_line(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    good = b"the last good checkpoint"
    (run_dir / "checkpoint.pt").write_bytes(good)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    res = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train.py"), f"env={TASK}", "train.lr=1e6", "train.steps=300",
         "data.num_demos=2", "data.val_episodes=1", "eval.episodes=1", "policy.num_cells=[32,32]",
         "logger=none", "train.progress=false", f"hydra.run.dir={run_dir}"],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=240,
    )
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert lines[0].startswith("error: training diverged at gradient step ")
    assert ": loss_bc is " in lines[0] and lines[0].endswith("(train.lr=1000000.0 may be too high)")
    assert not (run_dir / "results.json").exists()
    assert (run_dir / "checkpoint.pt").read_bytes() == good


def test_normalizers_keep_their_statistics_until_refitted(setup):
    from torchrl_il.policies.networks import InputNormalizer

    env, _, demos = setup
    first, rest = split_by_episode(demos, 3)
    policy = make_policy("gaussian", env.observation_spec[keys.OBSERVATION], env.action_spec)
    loss = BehaviorCloningLoss(policy)
    trainer = BCTrainer(loss, make_replay_buffer(first, loss, room=len(rest)), progress=False)
    norm = next(m for m in policy.modules() if isinstance(m, InputNormalizer))
    fitted = norm.loc.clone()
    assert torch.allclose(fitted, first.get(keys.OBSERVATION).mean(0))
    shifted = rest.clone()
    shifted.set(keys.OBSERVATION, shifted.get(keys.OBSERVATION) + 5.0)
    trainer.extend(shifted)
    assert torch.equal(norm.loc, fitted)  # frozen: the statistics of the first data
    trainer.refit_normalizers()
    both = torch.cat([first.get(keys.OBSERVATION), shifted.get(keys.OBSERVATION)])
    assert torch.allclose(norm.loc, both.mean(0), atol=1e-5)


def test_cosine_schedule_anneals_within_each_train_call(setup):
    env, _, demos = setup
    _, trainer = _trainer(env, demos.data, lr=1e-3, lr_schedule="cosine", lr_final=0.1)
    seen = []
    update = trainer._update

    def recording():
        seen.append(trainer.optimizer.param_groups[0]["lr"])
        return update()

    trainer._update = recording
    trainer.train(5)
    trainer.train(5)
    # lr * (f + (1 - f) * (1 + cos(pi i / n)) / 2), restarted at lr by the second call.
    expected = [1e-3 * (0.1 + 0.9 * 0.5 * (1 + torch.cos(torch.tensor(torch.pi * i / 5)).item())) for i in range(5)]
    assert seen == pytest.approx(expected * 2, rel=1e-6)
    assert seen[0] == 1e-3 and seen[4] == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5 * (1 - 0.809017)), rel=1e-5)
    _, constant = _trainer(env, demos.data, lr=1e-3)
    constant.train(3)
    assert constant.optimizer.param_groups[0]["lr"] == 1e-3
    with pytest.raises(ValueError, match="lr_schedule must be one of constant, cosine, got 'linear'"):
        _trainer(env, demos.data, lr_schedule="linear")
    with pytest.raises(ValueError, match=r"lr_final must be in \[0, 1\], got 2"):
        _trainer(env, demos.data, lr_schedule="cosine", lr_final=2)


def _tiny_trainer(tmp_path, **kwargs):
    from tensordict import TensorDict
    from torchrl.data import Bounded, Unbounded

    from torchrl_il.policies import make_gaussian_policy

    torch.manual_seed(0)
    loss = BehaviorCloningLoss(make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,))))
    generator = torch.Generator().manual_seed(0)
    demos = TensorDict({"observation": torch.randn(100, 3, generator=generator),
                        "expert_action": torch.rand(100, 1, generator=generator) * 2 - 1}, [100])
    return BCTrainer(loss, make_replay_buffer(demos, loss, batch_size=16), progress=False, lr_schedule="cosine",
                     checkpoint_path=tmp_path / "checkpoint.pt", generator=torch.Generator().manual_seed(1), **kwargs)


def test_a_stop_request_checkpoints_after_the_gradient_step_and_training_resumes_from_it(tmp_path):
    import signal

    from torchrl_il.io import load_torch_file
    from torchrl_il.runs import RunStopped, StopRequest, stop_requested

    whole = _tiny_trainer(tmp_path / "whole")
    whole.train(40)

    stopped = _tiny_trainer(tmp_path / "stopped", stop_on_request=True)
    calls = {"n": 0}
    original = stopped._update

    def update_then_signal():
        calls["n"] += 1
        if calls["n"] == 15:
            os.kill(os.getpid(), signal.SIGUSR1)
        return original()

    stopped._update = update_then_signal
    before = signal.getsignal(signal.SIGUSR1)
    with StopRequest(), pytest.raises(RunStopped, match="stopped by SIGUSR1 at gradient step 15 of 40"):
        stopped.train(40)
    assert signal.getsignal(signal.SIGUSR1) is before and stop_requested() is None  # handlers restored
    state = load_torch_file(tmp_path / "stopped" / "checkpoint.pt", what="checkpoint")
    assert state["step"] == 15

    resumed = _tiny_trainer(tmp_path / "stopped", stop_on_request=True)
    resumed.load_state_dict(state, rng=True)
    resumed.train(40, start=resumed.step)
    assert resumed.step == 40
    for a, b in zip(resumed.loss_module.parameters(), whole.loss_module.parameters()):
        assert torch.equal(a, b)  # the same weights as a training that was never stopped
    with pytest.raises(ValueError, match="stop_on_request needs a checkpoint_path"):
        BCTrainer(resumed.loss_module, resumed.buffer, stop_on_request=True)
