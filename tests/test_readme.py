"""The README's library example runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_library_examples_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 2
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.episodes == 5
    assert 0.0 <= result.disagreement_rate <= 1.0
    assert "return" in capsys.readouterr().out
    # The DAgger example continues from the first one's policy and trainer.
    exec(compile(blocks[1], "README.md", "exec"), namespace)
    assert len(namespace["trainer"].buffer) == len(namespace["demos"]) + 2000
    assert namespace["dagger_result"].episodes == 5
    assert "after DAgger" in capsys.readouterr().out


def test_readme_quickstart_has_two_commands():
    text = README.read_text()
    quick = text.split("## Quickstart", 1)[1].split("##", 1)[0]
    commands = re.findall(r"^make \w+", quick, flags=re.M)
    assert commands == ["make demo", "make test"]
