"""The package's public names, and what importing it and composing a config cost."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import torchrl_il
from torchrl_il.lazy import lazy_exports

ROOT = Path(__file__).resolve().parents[1]
#: What only a job needs: ``--help`` and the composition of a config load none of it.
HEAVY = ("torch", "torchrl", "tensordict", "dm_control", "mujoco", "wandb")


def test_every_public_name_resolves():
    for name in torchrl_il.__all__:
        assert getattr(torchrl_il, name) is not None, name
    assert torchrl_il.__all__ == sorted(set(torchrl_il.__all__))
    assert {"make_env", "BCTrainer", "evaluate", "make_policy"} <= set(torchrl_il.__all__)
    assert set(torchrl_il.__all__) <= set(dir(torchrl_il))


@pytest.mark.slow
def test_importing_the_package_imports_no_subpackage():
    code = "import sys, torchrl_il; print(sorted(m for m in sys.modules if m.startswith(('torchrl_il.', 'torch')) and m != 'torchrl_il'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['torchrl_il.lazy']"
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


def _loaded_after(script: str, *args: str) -> list[str]:
    """The top-level packages of :data:`HEAVY` that running ``scripts/<script> args`` loads."""
    code = ("import json, runpy, sys\n"
            f"sys.argv = [{script!r}, *{list(args)!r}]\n"
            "try:\n"
            f"    runpy.run_path({str(ROOT / 'scripts' / script)!r}, run_name='__main__')\n"
            "except SystemExit:\n"
            "    pass\n"
            f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({list(HEAVY)!r}))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("script", ["train.py", "collect_demos.py", "train_expert.py", "export_dataset.py"])
def test_help_loads_none_of_the_stack(script):
    assert _loaded_after(script, "--help") == []


@pytest.mark.slow
def test_composing_a_config_loads_none_of_the_stack():
    assert _loaded_after("train.py", "--cfg", "job", "algo=dagger", "env=reacher_hard") == []


def test_lazy_exports_load_on_first_use_and_refuse_unknown_names():
    getattr_, dir_, all_ = lazy_exports("torchrl_il", {"torchrl_il.io": ("atomic_write_json",)})
    from torchrl_il.io import atomic_write_json

    assert all_ == ["atomic_write_json"] and "atomic_write_json" in dir_()
    assert getattr_("atomic_write_json") is atomic_write_json
    assert getattr_("keys") is sys.modules["torchrl_il.keys"]  # a submodule
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        getattr_("no_such_name")
    with pytest.raises(ValueError, match="'x' is exported by both torchrl_il.a and torchrl_il.b"):
        lazy_exports("torchrl_il", {"a": ("x",), "b": ("x",)})
