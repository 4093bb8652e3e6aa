"""The BC / DAgger / GAIL comparison: labels, environment steps, curves."""

import json

import pytest

from torchrl_il.analysis.adversarial import (
    adversarial_section,
    algo_label,
    carried_rows,
    comparison_rows,
    comparison_table,
    comparison_verdicts,
    dagger_curve,
    gail_curve,
    load_comparison,
    plot_comparison,
)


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


def _bc_and_gail():
    results = [_run("bc", s, v) for s, v in ((0, 0.2), (1, 0.4))]
    return results + [_run("gail", s, v, evaluations=[
        {"env_steps": 40_000, "expert_labels": 10_000, "normalized_return": v}]) for s, v in ((0, 0.5), (1, 0.7))]


def test_verdicts_compare_gail_with_bc():
    (line,) = comparison_verdicts(comparison_rows(_bc_and_gail()))
    assert line == ("- cartpole_swingup: GAIL (0.600) beats BC (0.300) in the mean over seeds, from the same 10,000 "
                    "demonstration labels, with 40,000 environment steps of its own; the two 95% intervals overlap; "
                    "every seed of it is above every seed of BC.")
    rows = comparison_rows([_run("bc", 0, 0.9), _run("gail", 0, 0.1)])
    assert "does not beat BC (0.900)" in comparison_verdicts(rows)[0]
    assert comparison_verdicts(comparison_rows([_run("bc", 0, 0.9)])) == []


def test_section_and_figure(tmp_path):
    results = _bc_and_gail()
    text = adversarial_section(results, png=tmp_path / "adv.png")
    assert text.startswith("## Adversarial imitation (GAIL with a SAC learner) against BC and DAgger\n")
    assert "\n4 runs. Each cell is the final normalized return" in text
    assert comparison_table(comparison_rows(results)) in text
    assert text.endswith("\n![Normalized return against environment steps](adv.png)\n")
    plot_comparison(results, comparison_rows(results), tmp_path / "adv.png")
    assert (tmp_path / "adv.png").stat().st_size > 1000


def test_load_comparison_reads_every_folder(tmp_path):
    for name, result in (("a/0", _run("bc", 0, 0.2)), ("b/0", _run("gail", 0, 0.5))):
        (tmp_path / name).mkdir(parents=True)
        (tmp_path / name / "results.json").write_text(json.dumps(result))
    (tmp_path / "b" / "1").mkdir()
    (tmp_path / "b" / "1" / "status.json").write_text(json.dumps({"status": "running"}))
    results, missing = load_comparison([tmp_path / "a", tmp_path / "b"])
    assert [r["algo"] for r in results] == ["bc", "gail"]
    assert missing == [f"1 job(s) below {tmp_path / 'b'} have no results.json and are left out: "
                       "1 (killed or still running)"]
    (tmp_path / "c").mkdir()
    with pytest.raises(FileNotFoundError, match="no results.json below .*c: no run there completed"):
        load_comparison([tmp_path / "c"])


def test_a_partial_regeneration_carries_the_other_rows_apart():
    old = adversarial_section(_bc_and_gail())
    new_rows = comparison_rows([_run("bc", 0, 0.9)])
    carried = carried_rows(old, new_rows)
    assert len(carried) == 1 and carried[0].startswith("| cartpole_swingup | gail | 0.600 ± ")
    text = adversarial_section([_run("bc", 0, 0.9)], carried=carried)
    new_table, _, rest = text.partition("Not rerun on this code")
    assert "| gail |" not in new_table and "| bc | 0.900 |" in new_table
    assert carried[0] in rest and "| bc |" not in rest
    # Carried once more, the same row stays, once.
    assert carried_rows(text, new_rows) == carried
