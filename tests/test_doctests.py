"""The docstring examples of the package run as written (the equivalent of ``--doctest-modules``)."""

import doctest
import importlib
import pkgutil

import pytest

import torchrl_il

FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
# Modules whose every example is marked ``+SKIP``, each with the reason it cannot run here.
ONLY_SKIPPED = {
    "torchrl_il.loggers.wandb_reader": "reads a finished wandb run from disk, which needs wandb's service process",
}


def _module_names() -> list[str]:
    return sorted(info.name for info in pkgutil.walk_packages(torchrl_il.__path__, prefix="torchrl_il."))


def _examples(name: str) -> list[doctest.DocTest]:
    # The finder keeps the objects defined in the module, not the names it imports.
    return [test for test in doctest.DocTestFinder().find(importlib.import_module(name)) if test.examples]


MODULES = _module_names()
WITH_EXAMPLES = [name for name in MODULES if _examples(name)]


def test_the_walk_finds_the_package_and_its_examples():
    assert {"torchrl_il.envs.make", "torchrl_il.objectives.bc", "torchrl_il.io"} <= set(MODULES)
    assert len(WITH_EXAMPLES) >= 40


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples_run(name):
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    for test in _examples(name):
        runner.run(test)
    results = runner.summarize(verbose=False)
    if name in ONLY_SKIPPED:
        assert results.attempted == 0, f"{name} runs examples now: take it off ONLY_SKIPPED"
        pytest.skip(ONLY_SKIPPED[name])
    assert results.attempted > 0
    assert results.failed == 0, f"{name}: {results.failed} of {results.attempted} examples failed (output above)"
