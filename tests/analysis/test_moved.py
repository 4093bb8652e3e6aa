"""What moved between two versions of a results page."""

from torchrl_il.analysis.moved import compare, moved_report

OLD = """# Results
<!-- bc-demos -->
## BC
| task | algo | n=1 | n=25 |
|---|---|---|---|
| cartpole_swingup | bc | 0.200 ± 0.124 | 0.286 ± 0.138 |
| reacher_easy | bc | 0.141 ± 0.229 | 0.883 ± 0.443 |

- n=25: 1 of 2 groups reach 0.8: yes
<!-- /bc-demos -->
<!-- multimodal -->
| policy | success, deterministic | per seed |
|---|---|---|
| gaussian | 0% ± 0 | 60%, 57% |
| mog | 94% ± 17 | 0%, 25% |

- gaussian, deterministic: success 0%; at most 40%: yes.
<!-- /multimodal -->
<!-- old-only -->
x
<!-- /old-only -->
"""

NEW = OLD.replace("0.883 ± 0.443", "0.610 ± 0.200").replace("0.286 ± 0.138", "0.300 ± 0.100") \
    .replace("0% ± 0 | 60%", "48% ± 20 | 60%").replace("success 0%; at most 40%: yes", "success 48%; at most 40%: no") \
    .replace("<!-- old-only -->\nx\n<!-- /old-only -->\n", "")


def test_moves_are_keyed_by_row_and_column_and_thresholded():
    moves, changes, only = compare(OLD, NEW)
    assert [(m.section, m.row, m.column, m.old, m.new) for m in moves] == [
        ("bc-demos", "reacher_easy / bc", "n=25", 0.883, 0.61),  # 0.286 -> 0.300 is under 0.05
        ("multimodal", "gaussian", "success, deterministic", 0.0, 48.0),  # 48 points
    ]
    assert [(c.section, c.old, c.new) for c in changes] == [("multimodal", "yes", "no")]
    assert only == ["old-only (gone)"]
    text = moved_report(OLD, NEW)
    assert "| reacher_easy / bc | n=25 | 0.883 | 0.61 | -0.273 |" in text
    assert "multimodal: gaussian, deterministic: success #%; at most #%: yes -> no" in text


def test_an_unchanged_page_has_no_moves():
    assert "No figure moved by that much." in moved_report(OLD, OLD)
