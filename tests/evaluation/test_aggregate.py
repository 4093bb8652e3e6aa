import json
import math

import pytest

from torchrl_il.evaluation.aggregate import (
    confidence_interval,
    load_results,
    plot_summary,
    summarize,
    summary_page,
    to_markdown,
    write_summary,
)


def test_confidence_interval_student_t():
    mean, half = confidence_interval([1.0, 2.0, 3.0])
    assert mean == pytest.approx(2.0)
    # s = 1, n = 3, t(0.975, 2) = 4.303
    assert half == pytest.approx(4.303 / math.sqrt(3), rel=1e-4)
    assert math.isnan(confidence_interval([5.0])[1])


def _result(task, demos, seed, value):
    return {"task": task, "algo": "bc", "policy": "gaussian", "seed": seed,
            "data": {"demo_episodes": demos}, "eval": {"normalized_return": value}}


def test_summarize_groups_by_row_and_column(tmp_path):
    results = [_result("a", 1, s, v) for s, v in enumerate([0.1, 0.2, 0.3])]
    results += [_result("a", 5, s, 0.9) for s in range(3)] + [_result("b", 5, 0, 0.5)]
    summary = summarize(results)
    assert set(summary) == {("a", "bc", "gaussian"), ("b", "bc", "gaussian")}
    cell = summary[("a", "bc", "gaussian")][1]
    assert cell.mean == pytest.approx(0.2) and cell.seeds == 3
    assert summary[("a", "bc", "gaussian")][5].half_width == pytest.approx(0.0)
    table = to_markdown(summary)
    assert "| a | bc | gaussian | 0.200 ± 0.248 | 0.900 ± 0.000 |" in table
    assert "| b | bc | gaussian |  | 0.500 (n=1) |" in table
    png = plot_summary(summary, tmp_path / "p.png")
    assert png.stat().st_size > 1000


def test_load_results_reads_completed_runs_only(tmp_path):
    (tmp_path / "0").mkdir()
    (tmp_path / "0" / "results.json").write_text(json.dumps(_result("a", 1, 0, 0.5)))
    (tmp_path / "1").mkdir()  # a run that did not complete: no results.json
    assert len(load_results(tmp_path)) == 1
    with pytest.raises(FileNotFoundError, match="no results.json"):
        load_results(tmp_path / "1")


def test_load_results_names_the_jobs_without_results(tmp_path):
    (tmp_path / "0").mkdir()
    (tmp_path / "0" / "results.json").write_text(json.dumps(_result("a", 1, 0, 0.5)))
    (tmp_path / "1").mkdir()
    (tmp_path / "1" / "status.json").write_text(json.dumps({"status": "failed", "overrides": ["seed=1"]}))
    lines = []
    assert len(load_results(tmp_path, on_missing=lines.append)) == 1
    assert lines == [f"1 job(s) below {tmp_path} have no results.json and are left out: 1 (seed=1, failed)"]


def test_write_summary_and_its_page(tmp_path):
    results = [_result("a", 1, s, v) for s, v in enumerate([0.8, 0.9, 1.0])]
    results += [_result("b", 1, 0, 0.95), _result("b", 5, 0, 0.5)]
    summary = summarize(results)
    table, png = write_summary(summary, tmp_path / "out")
    assert (tmp_path / "out" / "summary.md").read_text() == table and png == tmp_path / "out" / "summary.png"
    rows = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert rows[0]["group"] == ["a", "bc", "gaussian"] and rows[0]["1"]["mean"] == pytest.approx(0.9)
    page = summary_page(summary, table, png, doc=tmp_path / "docs" / "page.md", multirun_dir="multirun/x",
                        n_runs=len(results), title="BC", command="python scripts/train.py -m", note="A note.")
    assert page.startswith("# BC\n\nProduced by:\n\n```bash\npython scripts/train.py -m\n"
                           "python scripts/aggregate.py multirun/x --doc ")
    assert "5 runs; each cell is the mean" in page and page.count("A note.") == 2
    assert "- demo_episodes=1: 2 of 2 groups reach a mean of at least 0.8 (a, b)" in page
    assert "- demo_episodes=5: 0 of 1 groups reach a mean of at least 0.8\n" in page
    assert "![BC](../out/summary.png)" in page


def test_iqm_over_tasks_is_rliables_stratified_bootstrap():
    from torchrl_il.evaluation.aggregate import iqm_over_tasks

    scores = {"dagger": {"a": [1.0, 0.9, 0.95, 0.97, 0.2], "b": [0.8, 0.85, 0.9, 0.99, 1.0]},
              "bc": {"a": [0.1, 0.2, 0.3, 0.4, 0.5], "b": [0.5, 0.5, 0.5, 0.5, 0.5]}}
    agg = iqm_over_tasks(scores, reps=500)
    # The IQM drops the lowest and the highest quarter (two each) of the 10 scores: dagger's 0.2 does not count.
    ten = sorted(scores["dagger"]["a"] + scores["dagger"]["b"])
    assert agg["dagger"].iqm == pytest.approx(sum(ten[2:8]) / 6)
    assert agg["dagger"].low <= agg["dagger"].iqm <= agg["dagger"].high and agg["dagger"].runs == 5
    assert agg["bc"].high < agg["dagger"].low  # the intervals separate
    assert iqm_over_tasks(scores, reps=500) == agg  # seeded: the same report twice
    with pytest.raises(ValueError, match="bc has no runs on c; every method needs every task"):
        iqm_over_tasks({"dagger": {"a": [1.0], "c": [1.0]}, "bc": {"a": [0.1]}}, reps=10)
