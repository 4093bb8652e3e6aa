"""The package's public names, and what importing it costs."""

import subprocess
import sys

import pytest

import torchrl_il


def test_every_public_name_resolves():
    for name in torchrl_il.__all__:
        assert getattr(torchrl_il, name) is not None, name
    assert sorted(torchrl_il.__all__) == sorted(torchrl_il._PUBLIC)


@pytest.mark.slow
def test_importing_the_package_imports_no_subpackage():
    code = "import sys, torchrl_il; print(sorted(m for m in sys.modules if m.startswith('torchrl_il.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    code = "import sys; from torchrl_il import make_env; print('torchrl_il.algorithms' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_subpackages_are_reachable_as_attributes_and_unknown_names_refused():
    assert torchrl_il.envs.make_env is torchrl_il.make_env
    try:
        torchrl_il.no_such_name
    except AttributeError as err:
        assert "no_such_name" in str(err)
    else:
        raise AssertionError("an unknown name resolved")
