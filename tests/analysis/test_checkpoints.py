"""The dm-control side of the compounding-error study: matching, drift, and the script."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize

from torchrl_il.analysis import Checkpoint, match_by_eps, state_drift
from torchrl_il.config import register_configs
from torchrl_il.experiment import run

ROOT = Path(__file__).resolve().parents[2]
register_configs()


def _ckpt(algo, round_, eps):
    return Checkpoint("t", algo, 0, round_, 1000 * (round_ + 1), Path("x"), {}, eps=eps)


def test_match_by_eps_takes_the_closest_pair_within_the_tolerance():
    bc = [_ckpt("bc", 0, 0.10), _ckpt("bc", 1, 0.05), _ckpt("bc", 2, 0.02)]
    dagger = [_ckpt("dagger", 1, 0.30), _ckpt("dagger", 2, 0.055)]
    a, b = match_by_eps(bc, dagger)
    assert (a.round, b.round) == (1, 2)
    assert match_by_eps(bc, [_ckpt("dagger", 1, 0.5)]) is None  # nothing within 20%
    assert match_by_eps([_ckpt("bc", 0, 0.0)], [_ckpt("dagger", 1, 0.0)]) is None  # eps not estimable


def test_state_drift_is_zero_on_the_expert_states_and_grows_away_from_them():
    g = torch.Generator().manual_seed(0)
    expert = torch.randn(2000, 3, generator=g)
    reference = expert[:1000].reshape(10, 100, 3)
    drifting = reference + torch.linspace(0, 3, 100).reshape(1, 100, 1)
    learner, level = state_drift(drifting, expert, reference, buckets=5)
    assert torch.allclose(level, torch.zeros(5), atol=1e-3)  # cdist rounding
    assert learner[0] < learner[-1] and bool((learner[1:] >= learner[:-1]).all())


@pytest.mark.slow
def test_chain_script_runs(tmp_path):
    doc = tmp_path / "page.md"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "compounding_error.py"), "chain", "--rollouts",
                           "500", "--bootstrap", "50", "--steps", "300", "--png", str(tmp_path / "c.png"),
                           "--doc", str(doc)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = doc.read_text()
    assert "<!-- compounding-chain -->" in text and "| library DAgger |" in text
    assert (tmp_path / "c.png").is_file()


@pytest.mark.slow
def test_dmcontrol_study_on_tiny_runs(tmp_path):
    overrides = ["env=point_mass_easy", "algo.rounds=2", "algo.labels_per_round=200", "algo.episode_steps=100",
                 "algo.steps_per_round=30", "eval.episodes=2", "logger=none", "train.progress=false",
                 "policy=deterministic", "policy.num_cells=[32]"]
    for algo in ("bc", "dagger"):
        with initialize(version_base=None, config_path="../../conf"):
            cfg = compose("config", overrides=[*overrides, f"algo={algo}"])
        out = tmp_path / "runs" / algo
        run(cfg, out)
        # The study reads each run's composed config, as Hydra writes it.
        (out / ".hydra").mkdir()
        from omegaconf import OmegaConf

        OmegaConf.save(cfg, out / ".hydra" / "config.yaml")
    doc = tmp_path / "page.md"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "compounding_error.py"), "dmcontrol",
                           str(tmp_path / "runs"), "--episodes", "2", "--held-out", "2", "--bootstrap", "20",
                           "--within", "10", "--png", str(tmp_path / "d.png"), "--doc", str(doc)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = doc.read_text()
    assert "| point_mass_easy | bc |" in text and "| point_mass_easy | dagger |" in text
    assert "| own eps |" in text and "| 1/eps | exponent, T to 1/eps [95% CI] |" in text
    assert (tmp_path / "d.png").is_file()
