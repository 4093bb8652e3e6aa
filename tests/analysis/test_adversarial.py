"""The BC / DAgger / GAIL comparison: labels, environment steps, curves."""

import pytest

from torchrl_il.analysis.adversarial import algo_label, comparison_rows, comparison_table, dagger_curve, gail_curve


def _run(algo, seed, value, **extra):
    labels = {"bc": 10_000, "dagger": 40_000, "gail": 10_000}[algo]
    data = {"expert_labels": labels, **({"env_steps": 40_000} if algo in ("gail", "dagger") else {})}
    return {"task": "cartpole_swingup", "algo": algo, "seed": seed, "eval": {"normalized_return": value},
            "data": data, "time": {"total_s": 120.0}, **extra}


def test_rows_count_labels_and_environment_steps():
    results = [_run("bc", s, v) for s, v in ((0, 0.2), (1, 0.4))]
    results += [_run("gail", s, v, evaluations=[
        {"env_steps": 20_000, "expert_labels": 10_000, "normalized_return": v / 2},
        {"env_steps": 40_000, "expert_labels": 10_000, "normalized_return": v}]) for s, v in ((0, 0.5), (1, 0.7))]
    results += [_run("gail", 0, 0.9, algo_settings={"bc_steps": 3000})]
    results += [_run("dagger", 0, 0.8, rounds=[
        {"data": {"expert_labels": 10_000}, "eval": {"normalized_return": 0.3}},
        {"data": {"expert_labels": 20_000}, "eval": {"normalized_return": 0.8}}])]
    rows = {r["algo"]: r for r in comparison_rows(results)}
    assert list(rows) == ["bc", "dagger", "gail", "gail+bc"]
    assert rows["bc"]["mean"] == pytest.approx(0.3) and rows["bc"]["env_steps"] == 10_000
    assert rows["gail"]["env_steps"] == 50_000 and rows["gail"]["expert_labels"] == 10_000
    assert rows["gail"]["per_seed"] == [0.5, 0.7] and rows["gail+bc"]["seeds"] == 1
    assert rows["dagger"]["env_steps"] == 40_000
    assert gail_curve(results, "cartpole_swingup")[1][:2] == (50_000, pytest.approx(0.6))
    assert dagger_curve(results, "cartpole_swingup") == [(10_000, 0.3, 0.0), (20_000, 0.8, 0.0)]
    table = comparison_table(list(rows.values()))
    assert "| cartpole_swingup | gail | 0.600 ± " in table and "| 50,000 |" in table
    assert algo_label(results[-1]) == "dagger" and algo_label(results[4]) == "gail+bc"
