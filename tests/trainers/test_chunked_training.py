"""Training with action chunks: chunk=1 is today's run bit for bit, chunk=4 trains end to end."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded

from torchrl_il import keys
from torchrl_il.objectives import ActionChunkLoss, make_loss
from torchrl_il.policies import ActionChunkPolicy, make_policy
from torchrl_il.policies.gaussian import make_gaussian_policy
from torchrl_il.testing.behaviour import CASES, Case, classify, default_record_path, load_record, run_case
from torchrl_il.trainers import BCTrainer, make_replay_buffer

ROOT = Path(__file__).resolve().parents[2]
OBS, ACT = Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,))


def _episodes(n: int = 400, length: int = 50) -> TensorDict:
    generator = torch.Generator().manual_seed(0)
    observation = torch.randn(n, 3, generator=generator)
    label = torch.tanh(observation[:, :2] + 0.1 * torch.randn(n, 2, generator=generator))
    return TensorDict({keys.OBSERVATION: observation, keys.EXPERT_ACTION: label,
                       keys.EPISODE: torch.arange(n) // length}, [n])


def _train(policy, data, steps=30, **options):
    loss = make_loss(policy)
    trainer = BCTrainer(loss, make_replay_buffer(data, loss, batch_size=32), progress=False,
                        generator=torch.Generator().manual_seed(1), **options)
    return trainer.train(steps), trainer


def test_chunk_one_trains_bit_for_bit_as_the_head_alone():
    data = _episodes()
    torch.manual_seed(0)
    today = make_gaussian_policy(OBS, ACT, num_cells=(32,))
    torch.manual_seed(0)
    chunk_one = make_policy("gaussian", OBS, ACT, num_cells=(32,), chunk=1, execute=1)
    a, _ = _train(today, data)
    b, trainer = _train(chunk_one, data)
    loss = trainer.loss_module
    assert not isinstance(loss, ActionChunkLoss) and keys.CHUNK_IS_PAD not in loss.in_keys
    assert a["train/loss_bc"] == b["train/loss_bc"] and a["train/action_error"] == b["train/action_error"]
    assert all(torch.equal(p, q) for p, q in zip(today.parameters(), chunk_one.parameters()))


@pytest.mark.slow
def test_chunk_one_is_the_recorded_run():
    """The behaviour record's BC run, recorded before chunks existed, with chunk=1 spelled out: the same metrics."""
    (case,) = [c for c in CASES if c.name == "bc_gaussian"]
    recorded = load_record(default_record_path())[case.name]
    spelled = Case(case.name, case.script, (*case.args, "policy.chunk=1", "policy.execute=1"))
    result = classify(case.name, recorded, run_case(spelled, timeout=120))
    assert result.status == "same", result.line(case.name)


@pytest.mark.parametrize("name", ["gaussian", "deterministic", "diffusion", "act"])
def test_a_chunked_head_learns_its_chunks(name):
    """The labels are a function of the state, so each step of the chunk is learnt; the error falls."""
    data = _episodes()
    torch.manual_seed(0)
    policy = make_policy(name, OBS, ACT, num_cells=(32,), chunk=4, **({"ddim_steps": 2} if name == "diffusion" else {}))
    assert isinstance(policy, ActionChunkPolicy)
    loss = make_loss(policy)
    trainer = BCTrainer(loss, make_replay_buffer(data, loss, batch_size=64), val_data=data[:100], progress=False,
                        generator=torch.Generator().manual_seed(1), lr=3e-3)
    before = trainer.validation_loss()
    trainer.train(200)
    assert trainer.validation_loss() < before - 0.1


@pytest.mark.slow
def test_the_compiled_step_trains_a_chunked_head_as_the_eager_one():
    data = _episodes()
    torch.manual_seed(0)
    policy = make_policy("deterministic", OBS, ACT, num_cells=(32,), chunk=4)
    eager_policy = copy.deepcopy(policy)
    compiled, trainer = _train(policy, data, steps=5, compile=True)
    # The chunks are two more gathered columns: the whole step compiled, no fallback.
    assert {keys.EXPERT_ACTION_CHUNK, keys.CHUNK_IS_PAD} <= set(trainer._step.batch_keys)
    assert trainer._step.fusable and trainer._step._compiled_once
    eager, _ = _train(eager_policy, data, steps=5)
    assert compiled["train/loss_bc"] == pytest.approx(eager["train/loss_bc"], rel=1e-5)
    for p, q in zip(policy.parameters(), eager_policy.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_bc_with_chunks_trains_and_evaluates_through_the_train_script(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train.py"), "env=cartpole_balance", "policy=gaussian",
         "policy.chunk=4", "policy.num_cells=[64,64]", "train.steps=300", "data.num_demos=2", "data.val_episodes=1",
         "eval.episodes=2", "train.progress=false", "logger=none", f"hydra.run.dir={out}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["policy"]["chunk"] == 4 and res["policy"] == "gaussian"
    ev = res["eval"]
    assert ev["episodes"] == 2 and 0.0 <= ev["disagreement_rate"] <= 1.0
    # Trained: an untrained chunk head scores a validation loss near 1 and disagrees with
    # the expert on about half the states (0.97 and 0.54 measured).
    assert ev["val_loss"] < 0.0 and ev["disagreement_rate"] < 0.45
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["step"] == 300 and all(name.startswith("head.") for name in state["policy"])
