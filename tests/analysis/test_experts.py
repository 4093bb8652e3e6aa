"""The experts' pages: the learned experts' table, section and figure, and the experts page."""

from pathlib import Path

from torchrl_il.analysis.experts import (
    experts_page,
    learned_experts_section,
    learned_experts_table,
    plot_training_curves,
)

LOGS = Path(__file__).resolve().parents[2] / "docs" / "training_logs"


def test_learned_experts_table_section_and_figure(tmp_path):
    table, curves = learned_experts_table(1, logs=LOGS)
    rows = table.splitlines()
    assert rows[0].startswith("| task | action repeat |") and "return, 1 episodes (seeds 0-0)" in rows[0]
    assert [r.split(" | ")[0] for r in rows[2:]] == ["| cheetah_run", "| walker_walk"]
    assert "| 550 | 730 / 896 |" in rows[2] and "| 850 | 957 / 981 |" in rows[3]
    assert set(curves) == {"cheetah_run", "walker_walk"} and all(len(h) > 3 for h in curves.values())
    section = learned_experts_section(table, with_figure=True)
    assert section.startswith("## Shipped experts") and table in section
    assert section.endswith("![Evaluation return during SAC training](learned_experts.png)\n")
    assert "![" not in learned_experts_section(table, with_figure=False)
    plot_training_curves(curves, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert learned_experts_table(1, logs=None)[1] == {}


def test_experts_page_wraps_the_table():
    page = experts_page("| t |\n")
    assert page.startswith("# Experts\n\n") and page.endswith("side by side.\n\n| t |\n")
