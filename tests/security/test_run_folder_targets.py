"""A run folder's ``.hydra/config.yaml`` builds only a registered policy and a beta schedule.

Any other target is refused. The analysis loaders instantiate the policy a run's config names; a config edited
to name ``os.system``, ``builtins.exec``, ``builtins.open``, a name re-exported into
one of the package's modules, or to hide a ``_target_`` in an option, is refused in
one line naming the file and the target, and the marker the target would create
never appears.
"""

import re
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_il.analysis import load_checkpoints
from torchrl_il.analysis.multimodal import load_policy
from torchrl_il.config import ConfigError, read_run_config
from tests.security.test_checkpoints import make_run, multimodal_script_error, run_config



def _targets(marker: Path) -> dict[str, dict]:
    """policy node -> what would create ``marker`` if it were built."""
    return {
        "os.system": {"_target_": "os.system", "command": f"touch {marker}"},
        "builtins.exec": {"_target_": "builtins.exec", "source": f"open({str(marker)!r}, 'w')"},
        "builtins.open": {"_target_": "builtins.open", "file": str(marker), "mode": "w"},
        "torchrl_il.io.os.system": {"_target_": "torchrl_il.io.os.system", "command": f"touch {marker}"},
        "private": {"_target_": "torchrl_il.io._atomic", "path": str(marker), "write": None},
        "not a policy": {"_target_": "torchrl_il.io.atomic_write_json", "obj": {}, "path": str(marker)},
        "nested": {"_target_": "torchrl_il.policies.make_gaussian_policy", "name": "gaussian",
                   "num_cells": {"_target_": "builtins.open", "file": str(marker), "mode": "w"}},
    }


CASES = ["os.system", "builtins.exec", "builtins.open", "torchrl_il.io.os.system", "private", "not a policy",
         "nested"]
EXPECTED = {
    "os.system": "_target_ 'os.system' is refused: it is outside the torchrl_il package",
    "builtins.exec": "_target_ 'builtins.exec' is refused: it is outside the torchrl_il package",
    "builtins.open": "_target_ 'builtins.open' is refused: it is outside the torchrl_il package",
    "torchrl_il.io.os.system": "_target_ 'torchrl_il.io.os.system' is refused: torchrl_il.io.os is not defined "
                               "in torchrl_il",
    "private": "_target_ 'torchrl_il.io._atomic' is refused: '_atomic' is not a public name",
    "not a policy": "policy._target_ 'torchrl_il.io.atomic_write_json' is not a policy factory; valid targets:",
    "nested": "the _target_ at policy.num_cells._target_ is refused",
}


def _planted_run(run_dir: Path, marker: Path, case: str, **kwargs) -> Path:
    cfg = run_config()
    cfg = OmegaConf.to_container(cfg)
    cfg["policy"] = _targets(marker)[case]
    make_run(run_dir, cfg=OmegaConf.create(cfg), **kwargs)
    return run_dir


@pytest.mark.parametrize("case", CASES)
def test_multimodal_loader_refuses_the_target(tmp_path, case):
    marker = tmp_path / "marker"
    run_dir = _planted_run(tmp_path / "run", marker, case)
    torch.save({"policy": {}}, run_dir / "checkpoint.pt")
    with pytest.raises(ConfigError) as err:
        load_policy(run_dir)
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{run_dir / '.hydra' / 'config.yaml'}: ")
    assert EXPECTED[case] in message
    assert not marker.exists()


@pytest.mark.parametrize("case", CASES)
def test_checkpoint_loader_refuses_the_target(tmp_path, case):
    marker = tmp_path / "marker"
    run_dir = _planted_run(tmp_path / "multirun" / "0", marker, case, algo="dagger", rounds=[1])
    (run_dir / "interactive" / "policies").mkdir(parents=True)
    torch.save({}, run_dir / "interactive" / "policies" / "round_001.pt")
    with pytest.raises(ConfigError) as err:
        load_checkpoints(tmp_path / "multirun")
    assert "\n" not in str(err.value) and EXPECTED[case] in str(err.value)
    assert not marker.exists()


def test_a_target_elsewhere_in_the_config_is_refused(tmp_path):
    marker = tmp_path / "marker"
    cfg = OmegaConf.to_container(run_config())
    cfg["env"]["_target_"] = "builtins.open"
    run_dir = make_run(tmp_path / "run", cfg=OmegaConf.create(cfg))
    with pytest.raises(ConfigError, match=r"the _target_ at env\._target_ is refused"):
        load_policy(run_dir)
    assert not marker.exists()


@pytest.mark.parametrize("target,message", [
    ("os.system", "algo.beta_schedule._target_ 'os.system' is refused: it is outside the torchrl_il package"),
    ("torchrl_il.io.atomic_write_json", "algo.beta_schedule._target_ 'torchrl_il.io.atomic_write_json' is not a "
                                        "beta schedule"),
])
def test_a_beta_schedule_target_must_be_a_beta_schedule(tmp_path, target, message):
    cfg = OmegaConf.to_container(run_config())
    cfg["algo"]["beta_schedule"] = {"_target_": "torchrl_il.collectors.schedules.ExponentialBeta", "p": 0.5}
    run_dir = make_run(tmp_path / "good", cfg=OmegaConf.create(cfg))
    assert read_run_config(run_dir).algo.beta_schedule.p == 0.5
    cfg["algo"]["beta_schedule"] = {"_target_": target, "command": f"touch {tmp_path / 'marker'}"}
    run_dir = make_run(tmp_path / "bad", cfg=OmegaConf.create(cfg))
    with pytest.raises(ConfigError) as err:
        load_policy(run_dir)
    assert "\n" not in str(err.value) and message in str(err.value)
    assert not (tmp_path / "marker").exists()


def test_unreadable_run_config_is_refused_in_one_line(tmp_path):
    run_dir = make_run(tmp_path / "run")
    (run_dir / ".hydra" / "config.yaml").write_text("policy: [unclosed\n")
    with pytest.raises(ConfigError, match=r"config\.yaml is not a readable run config: "):
        load_policy(run_dir)
    (run_dir / ".hydra" / "config.yaml").write_text("!!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match=r"config\.yaml is not a readable run config: "):
        load_policy(run_dir)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["torchrl_il.io.os.system"])
def test_target_through_the_multimodal_script(tmp_path, case):
    """``scripts/multimodal.py unimodal DIR --episodes 1``: one line, status 2, before any evaluation."""
    marker = tmp_path / "marker"
    run_dir = _planted_run(tmp_path / "multirun" / "0", marker, case)
    torch.save({"policy": {}}, run_dir / "checkpoint.pt")
    line = multimodal_script_error(tmp_path / "multirun")
    assert re.fullmatch(r"error: .*config\.yaml: policy\._target_ .* is refused: .*", line), line
    assert not marker.exists()
