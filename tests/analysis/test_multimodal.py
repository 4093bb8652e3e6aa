"""The multimodal study: its tables from results, and the script on tiny real runs."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize
from omegaconf import OmegaConf

from torchrl_il.analysis.multimodal import (
    _by_head,
    _per_head,
    _preset_of,
    obstacle_checks,
    obstacle_rows,
    obstacle_section,
    settings_section,
    side_split,
    start_share,
    unimodal_rows,
    unimodal_section,
)
from torchrl_il.config import register_configs
from torchrl_il.experiment import run
from torchrl_il.run_dir import NoRunsSelectedError, RunDir
from torchrl_il.sweeps import read_sweep

ROOT = Path(__file__).resolve().parents[2]
register_configs()


def _outcomes(success, side):
    return {"success": success, "side": side, "touched": [not s for s in success], "reached": success}


def _result(policy, seed, det, sample, task="point_mass_obstacle", normalized=0.9):
    return {"task": task, "algo": "bc", "policy": policy, "seed": seed,
            "eval": {"success_rate": sum(det[0]) / len(det[0]), "outcomes": _outcomes(*det),
                     "episodes": len(det[0]), "normalized_return": normalized},
            "eval_sample": {"success_rate": sum(sample[0]) / len(sample[0]), "outcomes": _outcomes(*sample)}}


def test_side_split_counts_successful_episodes_only():
    assert side_split([_outcomes([True, True, False, True], [1, -1, 1, 1])]) == (2, 1)
    assert side_split([_outcomes([False], [0]), _outcomes([True], [-1])]) == (0, 1)


def test_obstacle_rows_pool_sides_and_average_success_over_seeds():
    results = [
        _result("mog", 0, ([True, True], [1, 1]), ([True, True], [1, -1])),
        _result("mog", 1, ([True, False], [-1, 0]), ([True, True], [-1, -1])),
        _result("gaussian", 0, ([False, False], [0, 0]), ([True, False], [1, 0])),
    ]
    rows = obstacle_rows(results)
    assert [r.policy for r in rows] == ["gaussian", "mog"]  # the baseline first
    mog = rows[1]
    assert mog.seeds == 2
    assert mog.success["deterministic"][0] == pytest.approx(0.75)
    assert mog.success["sample"][0] == pytest.approx(1.0)
    assert mog.sides["deterministic"] == (2, 1) and mog.sides["sample"] == (1, 3)
    assert mog.per_seed_sides["sample"] == [(1, 1), (0, 2)]
    assert mog.left_share("sample") == pytest.approx(0.25)
    assert rows[0].left_share("deterministic") is None


def _demo_result(policy, seed, demos, det_success, left, right):
    """A run at ``demos`` demonstrations: ``det_success`` of 10 deterministic episodes
    succeed; ``left`` and ``right`` sampled episodes succeed on each side."""
    det = ([True] * det_success + [False] * (10 - det_success), [1] * det_success + [0] * (10 - det_success))
    sample = ([True] * (left + right), [1] * left + [-1] * right)
    return {**_result(policy, seed, det, sample), "data": {"demo_episodes": demos, "expert_labels": 250 * demos}}


def test_obstacle_checks_judge_each_block_of_five_seeds_and_demo_count_apart():
    results = []
    for seed in range(10):
        # At 20 demonstrations the claims hold on both blocks; at 10 the mixture fails on seed 7
        # and the Gaussian succeeds on seeds 0-2 (60% over seeds 0-4).
        results += [_demo_result("gaussian", seed, 20, 1, 3, 3), _demo_result("mog", seed, 20, 10, 5, 5),
                    _demo_result("gaussian", seed, 10, 10 if seed < 3 else 0, 3, 3),
                    _demo_result("mog", seed, 10, 0 if seed == 7 else 10, 5, 4)]
    balanced = {(r["data"]["demo_episodes"], r["policy"], r["seed"]): 0.5 for r in results}
    checks = {(c.demos, c.seeds): c for c in obstacle_checks(results, balanced)}
    assert sorted(checks) == [(10, (0, 4)), (10, (5, 9)), (20, (0, 4)), (20, (5, 9))]
    assert checks[(20, (0, 4))].holds and checks[(20, (5, 9))].holds
    assert checks[(20, (0, 4))].gaussian == pytest.approx(0.1)
    low = checks[(10, (0, 4))]
    assert low.gaussian == pytest.approx(0.6) and not low.gaussian_fails and not low.holds
    assert low.below == [] and low.unbalanced == []
    high = checks[(10, (5, 9))]
    assert high.gaussian_fails and high.below == ["mog"] and high.multimodal["mog"] == pytest.approx(0.8)
    assert not high.holds
    # The balance claim is judged on the sampled actions at the start, averaged over the
    # block's seeds, not on the sides of the sampled successes (all left here, yet it holds).
    block = [_demo_result("gaussian", s, 20, 0, 1, 1) for s in range(5)] \
        + [_demo_result("mog", s, 20, 10, 9, 0) for s in range(5)]
    even = obstacle_checks(block, {(20, "mog", s): [0.2, 0.8, 0.5, 0.6, 0.4][s] for s in range(5)})[0]
    assert even.shares["mog"] == pytest.approx(0.5) and even.unbalanced == [] and even.holds
    lopsided = obstacle_checks(block, {(20, "mog", s): 0.75 for s in range(5)})[0]
    assert lopsided.shares["mog"] == pytest.approx(0.75)
    assert lopsided.unbalanced == ["mog"] and not lopsided.holds
    # A share not measured on every seed of the block is no pass either.
    unmeasured = obstacle_checks(block, {(20, "mog", s): 0.5 for s in range(4)})[0]
    assert unmeasured.shares["mog"] is None and unmeasured.unbalanced == ["mog"] and not unmeasured.holds
    partial = obstacle_checks([_demo_result("gaussian", s, 20, 0, 1, 1) for s in range(4)]
                              + [_demo_result("mog", s, 20, 10, 5, 5) for s in range(4)],
                              {(20, "mog", s): 0.5 for s in range(4)})[0]
    assert not partial.complete and not partial.holds
    # Without the Gaussian among the runs (a table of some heads beside the study's), the claims
    # judged are the heads': success and balance.
    heads_only = [_demo_result("mog", s, 20, 10, 5, 5) for s in range(5)]
    alone = obstacle_checks(heads_only, {(20, "mog", s): 0.5 for s in range(5)})[0]
    assert alone.gaussian is None and alone.holds
    weak = obstacle_checks([_demo_result("mog", s, 20, 8, 5, 5) for s in range(5)],
                           {(20, "mog", s): 0.5 for s in range(5)})[0]
    assert weak.below == ["mog"] and not weak.holds
    # A head that samples one side only on each seed (ACT's collapse: 0% or 100% left) fails
    # the per-seed rule even where its mean over the block falls inside 30-70%.
    coins = obstacle_checks(heads_only, {(20, "mog", s): [0.0, 1.0, 1.0, 0.0, 0.5][s] for s in range(5)})[0]
    assert coins.shares["mog"] == pytest.approx(0.5) and coins.unbalanced == []
    assert coins.one_sided == ["mog"] and not coins.holds and not coins.head_holds("mog")
    assert alone.head_holds("mog") and not weak.head_holds("mog")
    near = obstacle_checks(heads_only, {(20, "mog", s): [0.06, 0.94, 0.5, 0.5, 0.5][s] for s in range(5)})[0]
    assert near.one_sided == [] and near.holds


def test_unimodal_rows_give_the_ratio_to_the_gaussian():
    results = [_result(p, s, ([True], [1]), ([True], [1]), task="cartpole_swingup", normalized=v)
               for p, s, v in [("gaussian", 0, 0.8), ("gaussian", 1, 1.0), ("mog", 0, 0.9), ("mog", 1, 0.9)]]
    rows = unimodal_rows(results)
    assert [r["policy"] for r in rows] == ["gaussian", "mog"]
    assert rows[0]["ratio"] == pytest.approx(1.0) and rows[1]["ratio"] == pytest.approx(1.0)
    assert rows[1]["mean"] == pytest.approx(0.9) and rows[1]["seeds"] == 2


def _sweep(root, results):
    for i, res in enumerate(results):
        (root / str(i)).mkdir(parents=True)
        (root / str(i) / "results.json").write_text(json.dumps(res))
    return read_sweep(root)


def test_unimodal_section_from_the_runs_results(tmp_path):
    results = [_result(p, s, ([True], [1]), ([True], [1]), task="cartpole_swingup", normalized=v)
               for p, s, v in [("gaussian", 0, 0.8), ("gaussian", 1, 1.0), ("mog", 0, 0.9), ("mog", 1, 0.7)]]
    text = unimodal_section(_sweep(tmp_path / "runs", results), doc=Path("docs/results.md"))
    assert f"python scripts/multimodal.py unimodal {tmp_path / 'runs'} --doc docs/results.md\n```" in text
    assert "| cartpole_swingup | bc | gaussian | 2 | 0.900 ± 1.271 | 1.00 | - | - |" in text
    assert "| cartpole_swingup | bc | mog | 2 | 0.800 ± 1.271 | 0.89 | - | - |" in text
    assert text.endswith("- cartpole_swingup, bc: gaussian 0.900 (at least 0.8: yes); heads under 95% of it: mog.")


def test_unimodal_section_describes_the_runs_own_settings(tmp_path):
    config = {"algo": {"rounds": 10, "labels_per_round": 1000, "steps_per_round": 600, "warm_start": True,
                       "episode_steps": 50},
              "train": {"lr_schedule": "auto", "grad_clip": 0.0}, "policy": {"activation": "relu"},
              "backbone": {"angles": "sincos"}}
    results = [{**_result(p, 0, ([True], [1]), ([True], [1]), task="reacher_hard"), "config": config}
               for p in ("gaussian", "mog")]
    text = unimodal_section(_sweep(tmp_path / "runs", results), doc=Path("docs/results.md"))
    assert ("10 rounds of 1000 expert labels, 600 gradient steps per round (warm start, learning-rate "
            "schedule `auto`); on reacher_hard 50-step collection episodes, angles `sincos`, relu activations, "
            "no gradient clipping") in text
    assert "grad_clip=1.0" not in text and "activation=gelu" not in text


def test_unimodal_section_names_each_heads_labels_and_chunks(tmp_path):
    def config(labels, chunk):
        return {"algo": {"rounds": 10, "labels_per_round": labels, "steps_per_round": 600, "warm_start": True,
                         "episode_steps": 50},
                "train": {"lr_schedule": "auto", "grad_clip": 0.0}, "policy": {"activation": "relu", "chunk": chunk},
                "backbone": {"angles": "sincos"}}

    results = [{**_result(p, 0, ([True], [1]), ([True], [1]), task="reacher_hard"), "algo": "dagger",
                "config": config(labels, chunk)}
               for p, labels, chunk in (("gaussian", 1000, 1), ("diffusion", 1000, 1), ("act", 125, 8))]
    results[2]["data"] = {"expert_labels": 1000, "expert_actions": 6796}
    text = unimodal_section(_sweep(tmp_path / "runs", results), doc=Path("docs/results.md"),
                            section="multimodal-unimodal-diffusion-act")
    assert text.startswith("## Multimodal heads on unimodal tasks: diffusion, act\n")
    assert "--section multimodal-unimodal-diffusion-act\n```" in text
    assert "10 rounds of expert labels (125 for act; 1000 for gaussian, diffusion," in text
    assert "chunks of 8 for act wherever the algorithm labels the steps that follow a state" in text
    assert "| reacher_hard | dagger | act | 1 | 0.900 | 1.00 | 1,000 | 6,796 |" in text


def test_obstacle_section_needs_obstacle_runs(tmp_path):
    sweep = _sweep(tmp_path / "runs", [_result("mog", 0, ([True], [1]), ([True], [1]), task="cartpole_swingup")])
    with pytest.raises(NoRunsSelectedError, match=f"no point_mass_obstacle runs below {tmp_path / 'runs'}"):
        obstacle_section(sweep)


@pytest.mark.slow
def test_obstacle_study_on_tiny_runs(tmp_path):
    overrides = ["env=point_mass_obstacle", "data.num_demos=2", "data.val_episodes=1", "train.steps=20",
                 "train.val_every=0", "eval.episodes=2", "logger=none", "train.progress=false",
                 "policy.num_cells=[32]"]
    for policy in ("gaussian", "mog", "cvae"):
        with initialize(version_base=None, config_path="../../conf"):
            cfg = compose("config", overrides=[*overrides, f"policy={policy}"])
        out = tmp_path / "runs" / policy
        run(cfg, out)
        (out / ".hydra").mkdir()
        OmegaConf.save(cfg, out / ".hydra" / "config.yaml")
    doc = tmp_path / "page.md"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "multimodal.py"), "obstacle",
                           str(tmp_path / "runs"), "--doc", str(doc), "--png", str(tmp_path / "m.png"),
                           "--figure-episodes", "2", "--samples", "50"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = doc.read_text()
    assert "<!-- multimodal-obstacle -->" in text
    for policy in ("gaussian", "mog", "cvae"):
        assert f"| 2 | {policy} | 1 |" in text
    assert "The expert on the same seeds" in text
    assert "left share at the start" in text
    assert "python scripts/train.py -m +experiment=multimodal\n" in text  # no preset named: the study's
    assert (tmp_path / "m.png").stat().st_size > 10_000
    # The left share at the start is a share, and the settings table compares sweeps with it.
    share = start_share(tmp_path / "runs" / "mog", samples=20)
    assert 0.0 <= share <= 1.0
    sweep = read_sweep(tmp_path / "runs")
    table = settings_section({"lr_a": sweep, "lr_b": sweep}, root=Path("multirun/x"), share_samples=20)
    assert "python scripts/multimodal.py settings multirun/x" in table
    for setting in ("lr_a", "lr_b"):
        assert f"| {setting} | 2 | mog | 1 (0-0) |" in table
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "multimodal.py"), "settings", str(empty)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stderr.strip() == f"error: {empty} holds no sweep folders (one per setting)"
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "multimodal.py"), "sideways", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "invalid choice: 'sideways'" in bad.stderr


def test_the_section_names_the_preset_its_runs_were_launched_with(tmp_path):
    (tmp_path / "a" / ".hydra").mkdir(parents=True)
    (tmp_path / "a" / ".hydra" / "overrides.yaml").write_text("- policy=act\n- +experiment=multimodal_diffusion_act\n")
    (tmp_path / "b").mkdir()
    assert _preset_of(RunDir(tmp_path / "a")) == "multimodal_diffusion_act"
    assert _preset_of(RunDir(tmp_path / "b")) == "multimodal"


def test_the_section_names_each_heads_own_settings():
    def result(policy, lr, steps):
        return {"policy": policy, "config": {"train": {"lr": lr, "steps": steps}, "policy": {"num_cells": [256]}}}

    results = [result("diffusion", 1e-3, 6000), result("mog", 3e-4, 3000), result("gaussian", 1e-3, 3000)]
    assert _per_head(_by_head(results, "train.lr")) == "0.0003 for mog; 0.001 for gaussian, diffusion"
    assert _per_head(_by_head(results, "train.steps")) == "3000 for gaussian, mog; 6000 for diffusion"
    assert len(_by_head(results, "policy.num_cells")) == 1
