"""Summaries of interactive runs from synthetic results."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_il.evaluation.rounds import budget_table, curves, labels_to_reach, labels_to_target_table, plot_curves

ROOT = Path(__file__).resolve().parents[2]


def _run(task, algo, seed, returns, labels_per_round=1000):
    rounds = [{"round": i, "eval": {"normalized_return": r, "return_mean": 100 * r},
               "data": {"expert_labels": labels_per_round * (i + 1)}} for i, r in enumerate(returns)]
    return {"task": task, "algo": algo, "seed": seed, "rounds": rounds,
            "eval": rounds[-1]["eval"], "expert": {"return_mean": 100.0}, "random": {"return_mean": 0.0},
            "time": {"total_s": 10.0}, "data": {"expert_labels": rounds[-1]["data"]["expert_labels"]}}


RESULTS = [
    _run("t", "bc", 0, [0.1, 0.5, 0.96, 0.9]),
    _run("t", "bc", 1, [0.1, 0.4, 0.5, 0.97]),
    _run("t", "dagger", 0, [0.2, 0.99, 0.99, 0.99]),
    _run("t", "dagger", 1, [0.3, 0.5, 0.6, 0.7]),
]


def test_labels_to_reach_is_the_first_round_at_the_target():
    assert labels_to_reach(RESULTS[0], 0.95) == 3000
    assert labels_to_reach(RESULTS[1], 0.95) == 4000
    assert math.isinf(labels_to_reach(RESULTS[3], 0.95))


def test_labels_to_target_table_marks_unreached_seeds():
    table, values = labels_to_target_table(RESULTS, 0.95)
    assert values[("t", "bc")].reached == 2 and values[("t", "bc")].mean == 3500
    assert values[("t", "dagger")].reached == 1
    assert "(1/2 seeds; others > 4000)" in table
    assert "| t | dagger | 2000 (1/2 seeds; others > 4000) | 2000, - |" in table


def test_budget_table_takes_the_last_round_within_the_budget():
    table = budget_table(RESULTS, budgets=(1000, 3000))
    bc_row = next(line for line in table.splitlines() if "| bc |" in line)
    # 1k: rounds with 1000 labels: 0.1 and 0.1; 3k: 0.96 and 0.5.
    assert bc_row.startswith("| t | bc | 0.100 ± 0.000 | 0.730 ± ")
    # A budget no round of the run comes near has no value.
    assert "|  |" in budget_table(RESULTS, budgets=(100_000,))


def test_curves_and_plot(tmp_path):
    data = curves(RESULTS)
    assert [p[0] for p in data[("t", "dagger")]] == [1000, 2000, 3000, 4000]
    assert data[("t", "dagger")][1][1].mean == pytest.approx(0.745)
    assert plot_curves(data, tmp_path / "c.png").stat().st_size > 1000


@pytest.mark.slow
def test_aggregate_script_writes_a_section(tmp_path):
    for i, r in enumerate(RESULTS):
        d = tmp_path / "runs" / str(i)
        d.mkdir(parents=True)
        (d / "results.json").write_text(json.dumps(r))
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nkept\n\n<!-- interactive -->\nold\n<!-- /interactive -->\n\ntail\n")
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "aggregate.py"), str(tmp_path / "runs"),
                           "--interactive", "--doc", str(doc), "--png", str(tmp_path / "r.png")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = doc.read_text()
    assert "kept" in text and "tail" in text and "old" not in text
    assert "- t: dagger reaches it with" not in text  # not every dagger seed reaches it
    assert "- t: neither reaches the target on every seed within the budget" not in text
    assert "- t: bc reaches it with 3500 labels, dagger does not on every seed; "\
           "dagger needs no more labels than bc: no." in text
    assert (tmp_path / "r.png").is_file()
