"""The defaults sweep's plan, commands and report (the runs themselves are the sweep's)."""

import json
from pathlib import Path

import pytest

from torchrl_il.analysis.defaults import BC_DEMOS, EVAL_SEED, FACTORS, Variant, plan, report, sweep_command


def test_the_plan_changes_one_factor_at_a_time():
    variants = plan()
    assert len(variants) == sum(len(levels) for levels in FACTORS.values())
    assert {v.algos for v in variants if v.factor in ("steps_per_round", "warm_start")} == {("dagger",)}
    assert {v.algos for v in variants if v.factor == "bc_steps"} == {("bc",)}
    assert {v.algos for v in variants if v.factor == "head"} == {("bc", "dagger")}
    assert all("=" not in v.folder and "=" not in v.folder_at(("policy.scale_lb=0.3",)) for v in variants)
    assert variants[1].folder_at(("policy.scale_lb=0.3",)) == "head--gaussian_lb0.3__scale_lb-0.3"
    assert variants[0].folder_at(("policy=deterministic", "train.lr=3e-4")) == "head--gaussian_lb1e-4__policy-deterministic_lr-3e-4"
    with pytest.raises(ValueError, match="unknown factor 'depth'; valid factors: head, activation"):
        plan(("depth",))


def test_sweep_commands_keep_the_acceptance_seeds_unseen():
    variant = Variant("lr", "3e-4", ("train.lr=3e-4",), ("bc", "dagger"))
    bc = sweep_command(variant, ("reacher_easy", "reacher_hard"), "bc", 3, Path("/runs"))
    assert "seed=100,101,102" in bc and f"eval.seed={EVAL_SEED}" in bc and f"data.num_demos={BC_DEMOS}" in bc
    assert "env=reacher_easy,reacher_hard" in bc and "train.lr=3e-4" in bc and "hydra.sweep.dir=/runs/lr--3e-4" in bc
    dagger = sweep_command(variant, ("walker_walk",), "dagger", 2, Path("/runs"), ("policy=deterministic",),
                           locomotion=True)
    assert "algo=dagger" in dagger and "algo.rounds=20" in dagger and "policy=deterministic" in dagger
    assert "hydra.sweep.dir=/runs/lr--3e-4__policy-deterministic" in dagger  # a base point of its own
    assert not any(a.startswith("data.num_demos") for a in dagger)


def test_report_tabulates_each_level(tmp_path):
    jobs = [{"task": t, "algo": a, "seed": s, "normalized_return": v}
            for t, a, s, v in [("x", "bc", 100, 0.5), ("x", "bc", 101, 0.7), ("y", "bc", 100, 0.9),
                               ("x", "dagger", 100, 1.0)]]
    jobs[-1] |= {"hold_labels": 2000, "hold_confirmed": True}
    path = tmp_path / "lr--1e-3.json"
    path.write_text(json.dumps({"factor": "lr", "level": "1e-3", "jobs": jobs}))
    text = report([path])
    # mean over tasks (0.6 + 0.9) / 2; the IQM of x's first run and y's one run (a rectangular matrix)
    assert "| lr | 1e-3 | 0.600 ± " in text and "| 0.900 | 0.750 | 0.700 [0.700, 0.700] | 1 | the code's |" in text
    # dagger ran on x only, one seed, and held
    assert "| lr | 1e-3 | 1.000 |  | 1.000 | 1.000 [1.000, 1.000] | 1 of 1 | 1 |" in text
    assert "### bc, scripted tasks" in text and "locomotion" not in text  # no locomotion job: no such table
