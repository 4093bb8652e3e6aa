"""The runnable examples of the docs pages run as written."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.parametrize("page", ["policies.md", "tasks.md", "backbones.md", "learned_experts.md", "datasets.md"])
def test_docs_examples_run(page, capsys):
    blocks = re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(), flags=re.S)
    assert blocks, f"docs/{page} has no python example"
    for block in blocks:
        exec(compile(block, f"docs/{page}", "exec"), {})
    assert capsys.readouterr().out
