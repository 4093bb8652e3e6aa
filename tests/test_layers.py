"""The package's layers point down: a module never imports a layer above its own.

The order is the one ``docs/design.md`` declares. Checked twice: every import statement
of the package, at any depth (a function-local import counts), and, in a fresh
interpreter per layer, the modules that importing the layer actually loads.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "torchrl_il"

#: Bottom to top; names on one line are one layer (the leaf modules), and may import each other.
LAYERS = (
    ("lazy", "keys", "io", "cache", "instantiate", "run_dir", "runs", "sweeps", "loggers"),
    ("envs",),
    ("experts",),
    ("data",),
    ("policies",),
    ("objectives",),
    ("collectors",),
    ("evaluation",),
    ("trainers",),
    ("algorithms",),
    ("config",),
    ("analysis",),
    ("experiment",),
    ("cli",),
    ("testing",),
)
RANK = {name: i for i, names in enumerate(LAYERS) for name in names}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "torchrl_il" else None


def _imports(path: Path, source: str | None = None) -> list[tuple[int, str]]:
    """``(line, module)`` of every import of a ``torchrl_il`` module in a file, at any depth."""
    name = _module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text() if source is None else source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            if base == "torchrl_il":  # from torchrl_il import keys: the submodules named
                found += [(node.lineno, f"torchrl_il.{alias.name}") for alias in node.names]
            else:
                found.append((node.lineno, base))
    return [(line, module) for line, module in found if module.startswith("torchrl_il")]


def test_every_folder_and_leaf_module_has_a_layer():
    names = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()
             if (p.suffix == ".py" and p.name != "__init__.py") or (p.is_dir() and (p / "__init__.py").exists())}
    assert names == set(RANK), f"without a layer: {sorted(names - set(RANK))}; gone: {sorted(set(RANK) - names)}"


def test_design_doc_declares_this_order():
    text = (ROOT / "docs" / "design.md").read_text()
    line = next((l for l in text.splitlines() if l.startswith("Layers, bottom to top:")), None)
    assert line is not None, "docs/design.md has no 'Layers, bottom to top:' line"
    declared = [tuple(re.findall(r"`(\w+)`", part)) for part in line.split(":", 1)[1].split("→")]
    assert tuple(declared) == LAYERS


def test_no_module_imports_a_layer_above_its_own():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        here = _layer(_module_name(path))
        if here is None:
            continue
        for line, module in _imports(path):
            there = _layer(module)
            if there in RANK and RANK[there] > RANK[here]:
                upward.append(f"{path.relative_to(ROOT)}:{line}: {here} imports {module}")
    assert not upward, "\n".join(upward)


def test_the_checker_sees_function_local_and_relative_imports():
    probe = ROOT / "torchrl_il" / "envs" / "probe.py"
    source = "def f():\n    from torchrl_il.algorithms import ALGORITHMS\n\nfrom ..experts import make_expert\n"
    assert sorted(_imports(probe, source)) == [(2, "torchrl_il.algorithms"), (4, "torchrl_il.experts")]


@pytest.mark.slow
@pytest.mark.parametrize("layer", [name for names in LAYERS for name in names if name != "testing"])
def test_importing_a_layer_loads_nothing_above_it(layer):
    code = (f"import json, sys, torchrl_il.{layer}; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith('torchrl_il.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    above = sorted(m for m in loaded if RANK.get(_layer(m), -1) > RANK[layer])
    assert not above, f"import torchrl_il.{layer} loads {above}"
