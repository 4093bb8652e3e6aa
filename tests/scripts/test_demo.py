"""The default experiment's report: BC and DAgger side by side."""

import runpy
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
demo = runpy.run_path(str(ROOT / "scripts" / "demo.py"))


def _result(algo: str, value: float, disagreement: float) -> dict:
    rounds = [{"gradient_steps": 300 * (i + 1), "data": {"expert_labels": 1000 * (i + 1)},
               "eval": {"normalized_return": value}} for i in range(10)]
    return {"algo": algo, "eval": {"normalized_return": value, "disagreement_rate": disagreement, "episodes": 30},
            "data": {"expert_labels": 10_000}, "rounds": rounds}


def test_the_table_puts_the_runs_side_by_side_on_one_budget():
    text = demo["table"]([_result("dagger", 0.987, 0.05), _result("bc", 0.312, 0.41)])
    lines = text.splitlines()
    assert lines[0].split() == ["algorithm", "normalized", "return", "disagreement", "expert", "labels", "gradient",
                                "steps"]
    assert lines[1].split() == ["bc", "0.312", "0.410", "10,000", "3,000"]
    assert lines[2].split() == ["dagger", "0.987", "0.050", "10,000", "3,000"]
