"""Summaries of interactive runs from synthetic results."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_il.evaluation.rounds import (
    HoldPoint,
    area_under_curve,
    budget_table,
    compute_line,
    curves,
    imperfect_section,
    interactive_section,
    labels_comparison,
    labels_to_reach,
    labels_to_target_table,
    plot_curves,
    read_results_with_config,
)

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


def test_labels_to_reach_is_reach_and_hold_confirmed_by_twice_the_labels():
    assert labels_to_reach(RESULTS[0], 0.95) == HoldPoint(math.inf, False)  # crossed, then fell back
    assert labels_to_reach(RESULTS[1], 0.95) == HoldPoint(4000, False)  # held, but the run ends there
    assert labels_to_reach(RESULTS[2], 0.95) == HoldPoint(2000, True)  # held to 4000 = 2 x 2000
    assert labels_to_reach(RESULTS[2], 0.95, confirm=2.5) == HoldPoint(2000, False)
    assert labels_to_reach(RESULTS[3], 0.95) == HoldPoint(math.inf, False)
    assert [str(labels_to_reach(r, 0.95)) for r in RESULTS] == ["-", "(4000)", "2000", "-"]


def test_area_under_curve_is_the_mean_return_over_the_labels():
    # Trapezoids over 1000..4000 labels of 0.2, 0.99, 0.99, 0.99.
    assert area_under_curve(RESULTS[2]) == pytest.approx((0.595 + 0.99 + 0.99) / 3)
    assert area_under_curve(_run("t", "bc", 0, [0.4])) == 0.4


def test_labels_to_target_table_marks_unheld_seeds():
    table, values = labels_to_target_table(RESULTS, 0.95)
    assert values[("t", "bc")].reached == 0 and values[("t", "dagger")].reached == 1
    assert values[("t", "dagger")].mean == 2000
    assert values[("t", "bc")].final.mean == pytest.approx((0.9 + 0.97) / 2)
    assert "| t | bc | not held (> 4000) | -, (4000) | 0.935 ± " in table
    assert "| t | dagger | 2000 (1/2 seeds) | 2000, - | 0.845 ± " in table
    assert table.splitlines()[2].endswith("| 4000 | 4000 |")  # labels, queries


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
    doc.write_text("# Results\n\nkept\n\n<!-- interactive -->\nstale section\n<!-- /interactive -->\n\ntail\n")
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "aggregate.py"), str(tmp_path / "runs"),
                           "--interactive", "--doc", str(doc), "--png", str(tmp_path / "r.png")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = doc.read_text()
    assert "kept" in text and "tail" in text and "stale section" not in text
    assert "- t: dagger reaches it with" not in text  # not every dagger seed holds it
    # bc's seed 1 holds 0.95 only in its last round: not confirmed, so not counted.
    assert "- t: neither reaches the target on every seed within the budget; "\
           "dagger needs no more labels than bc: yes." in text
    assert (tmp_path / "r.png").is_file()


def _write(root, results):
    for i, r in enumerate(results):
        d = root / str(i)
        d.mkdir(parents=True)
        (d / "results.json").write_text(json.dumps(r))
    return root


def test_labels_comparison_and_compute_line():
    _, values = labels_to_target_table(RESULTS, 0.95)
    assert labels_comparison(values) == [
        "- t: neither reaches the target on every seed within the budget; dagger needs no more labels than bc: yes."]
    stamped = [dict(r, results_mtime=1000.0 + 60 * i) for i, r in enumerate(RESULTS)]
    assert compute_line(stamped) == ("Compute: 4 runs, 0.01 CPU-thread-hours of run time in all (sum of "
                                     "`time.total_s`, one thread per job), 3.2 minutes of wall-clock time from "
                                     "the first run's start to the last run's end.")


def test_interactive_section_reads_a_folder(tmp_path):
    runs = _write(tmp_path / "runs", RESULTS)
    (runs / "9").mkdir()
    (runs / "9" / "status.json").write_text(json.dumps({"status": "running"}))
    lines = []
    text = interactive_section(runs, target=0.95, png=tmp_path / "r.png", command="train", on_missing=lines.append)
    assert len(lines) == 1 and "9 (killed or still running)" in lines[0]
    assert text.startswith("## Interactive imitation: normalized return against expert labels\n")
    assert f"python scripts/aggregate.py {runs} --interactive --png {tmp_path / 'r.png'} --title " in text
    assert "| t | bc | 0.100 ± 0.000 | 0.730 ± " in text
    assert text.rstrip().endswith(f"![normalized return against expert labels]({tmp_path / 'r.png'})")
    assert (tmp_path / "r.png").stat().st_size > 1000


def test_imperfect_section_tabulates_by_expert_kind(tmp_path):
    runs = _write(tmp_path / "runs", RESULTS)
    (runs / "0" / ".hydra").mkdir()
    (runs / "0" / ".hydra" / "config.yaml").write_text("expert:\n  kind: delayed\n")
    results = read_results_with_config(runs)
    assert [r["expert_kind"] for r in results] == ["delayed", "scripted", "scripted", "scripted"]
    # The task's own expert is an interpolation in the composed config: the kind is the one
    # the run's results recorded, resolved.
    (runs / "1" / ".hydra").mkdir()
    (runs / "1" / ".hydra" / "config.yaml").write_text("expert:\n  kind: ${env.expert}\n")
    recorded = json.loads((runs / "1" / "results.json").read_text())
    (runs / "1" / "results.json").write_text(json.dumps({**recorded, "config": {"expert": {"kind": "scripted"}}}))
    assert read_results_with_config(runs)[1]["expert_kind"] == "scripted"
    text = imperfect_section(runs)
    assert text.startswith("## Imperfect experts\n")
    assert "| t | delayed | bc | 100.0 | 90.0 | 0.90 | 1 |" in text
    assert "| t | scripted | dagger | 100.0 ± 0.0 | 84.5 ± 184.2 | 0.84 | 2 |" in text
