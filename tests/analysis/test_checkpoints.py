"""The dm-control side of the compounding-error study: matching, drift, the rows and verdicts, and the script."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize

from torchrl_il.analysis import Checkpoint, match_by_eps, state_drift
from torchrl_il.analysis.checkpoints import COLUMNS, MIN_REACH, compounding_row, row_cells, verdict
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


def _rollout_costs(first_step_rate, after, *, episodes=200, horizon=400, seed=0):
    """0/1 costs: a first mistake at ``first_step_rate`` per step, then mistakes at rate ``after``."""
    g = torch.Generator().manual_seed(seed)
    first = (torch.rand(episodes, horizon, generator=g) < first_step_rate).float()
    off = (first.cumsum(-1) - first) > 0  # past the first mistake
    return torch.where(off, (torch.rand(episodes, horizon, generator=g) < after).float(), first)


def test_row_fits_up_to_one_over_eps_and_measures_eps_on_the_learners_own_states():
    costs = [_rollout_costs(0.02, 0.5, seed=0), _rollout_costs(0.02, 0.5, seed=1)]
    alive = [torch.ones(200, 400, dtype=torch.bool), torch.ones(200, 400, dtype=torch.bool)]
    alive[1][:, 300:] = False  # the second seed's episodes end after 300 steps: their cost there is 0
    costs[1] = costs[1] * alive[1]
    row = compounding_row(costs, [0.02, 0.03], alive, bootstrap=50, generator=torch.Generator().manual_seed(0))
    assert row.eps == pytest.approx(0.025) and row.reach == 40 and row.span == (10, 40)
    assert row.on_policy[0] == pytest.approx(costs[0].mean().item())
    assert row.on_policy[1] == pytest.approx(costs[1][:, :300].mean().item())
    steps = 200 * 400 + 200 * 300
    assert row.own == pytest.approx((costs[0].sum() + costs[1].sum()).item() / steps)
    # Past the first mistakes the per-step cost is that of the states off the expert's: 0.5.
    assert row.late == pytest.approx(0.5, abs=0.02)
    assert 1.3 < row.fit.exponent < 2.0 and row.whole.exponent < row.fit.exponent
    cells = row_cells(row)
    assert len(cells) == len(COLUMNS) and cells[2:4] == ["40", "10 to 40"]
    assert cells[0] == "0.0250 (0.0200, 0.0300)"
    assert row.survival == pytest.approx((torch.cat(costs)[:, :40].sum(-1) == 0).float().mean().item())


def test_a_short_one_over_eps_is_not_measurable_and_the_verdict_says_why():
    g = torch.Generator().manual_seed(0)
    reacher = compounding_row([_rollout_costs(0.4, 0.6)], [0.4], bootstrap=20, generator=g)
    assert reacher.reach == 2 < MIN_REACH and reacher.span is None and not reacher.fit.estimable
    assert row_cells(reacher)[3:5] == ["-", "not measurable (1/eps = 2 steps, under 20)"]
    assert reacher.whole.estimable  # the whole episode is fitted, for contrast
    dagger = compounding_row([_rollout_costs(0.02, 0.1)], [0.02], bootstrap=20, generator=g)
    line = verdict("reacher_hard", reacher, dagger)
    assert line.startswith("- reacher_hard: the exponent up to 1/eps is not measurable "
                           "(BC: 1/eps = 2 steps, under 20); ")
    assert f"({reacher.late:.4f} against {dagger.late:.4f})" in line
    assert f"BC errs at {reacher.own:.4f} ({reacher.own / 0.4:.1f}x its held-out eps)" in line


def test_verdict_compares_the_exponents_up_to_one_over_eps():
    g = torch.Generator().manual_seed(0)
    bc = compounding_row([_rollout_costs(0.01, 1.0, episodes=400)], [0.01], bootstrap=50, generator=g)
    dagger = compounding_row([torch.bernoulli(torch.full((400, 400), 0.01), generator=g)], [0.01], bootstrap=50,
                             generator=g)
    assert bc.fit.low > dagger.fit.high
    assert verdict("t", bc, dagger).startswith(f"- t: up to 1/eps, BC's exponent ({bc.fit}) is above DAgger's "
                                               f"({dagger.fit}) and the intervals do not overlap; BC's J(T)/T")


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
    assert "| on-policy eps (per seed) |" in text and "| 1/eps | fit range T | exponent, T to 1/eps [95% CI] |" in text
    assert "| J(T)/T at large T |" in text and "Why the fit ends at 1/eps" in text
    assert (tmp_path / "d.png").is_file()
