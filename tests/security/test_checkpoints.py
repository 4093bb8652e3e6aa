"""Checkpoints and round policies are read as weights only: a planted pickle never runs.

A payload whose ``__reduce__`` creates a marker file is planted as a BC run's
``checkpoint.pt`` and as an interactive run's ``round_XXX.pt``; both analysis loaders
refuse it in one line, and the marker never appears.
"""

import json
import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize
from omegaconf import OmegaConf

from torchrl_il.analysis import load_checkpoints
from torchrl_il.analysis.multimodal import load_policy
from torchrl_il.config import register_configs
from torchrl_il.io import CheckpointError

register_configs()
# torch notes that a plain pickle uses another protocol than its own files: that is the point here.
pytestmark = pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
ROOT = Path(__file__).resolve().parents[2]
TASK = "cartpole_balance"


class _Payload:
    """Unpickling this opens (creates) the marker file: code taken from a file ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def write_payload(path: Path, marker: Path, kind: str) -> Path:
    """A torch-format (``torch.save``) or plain pickle file whose loading creates ``marker``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "torch":
        torch.save({"policy": _Payload(marker)}, path)
    else:
        path.write_bytes(pickle.dumps(_Payload(marker)))
    return path


def run_config(**overrides):
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[f"env={TASK}", "policy.num_cells=[8,8]", "logger=none",
                                           *[f"{k}={v}" for k, v in overrides.items()]])
    return cfg


def make_run(run_dir: Path, *, algo: str = "bc", rounds: list | None = None, cfg=None) -> Path:
    """A run folder as a finished run leaves it: ``.hydra/config.yaml`` and ``results.json``."""
    (run_dir / ".hydra").mkdir(parents=True, exist_ok=True)
    cfg = cfg if cfg is not None else run_config()
    OmegaConf.save(cfg, run_dir / ".hydra" / "config.yaml")
    res = {"task": TASK, "algo": algo, "policy": "gaussian", "seed": 0,
           "eval": {"normalized_return": 0.5, "episodes": 1}}
    if rounds is not None:
        res["rounds"] = [{"round": r, "data": {"expert_labels": 10 * r}} for r in rounds]
    (run_dir / "results.json").write_text(json.dumps(res))
    return run_dir


def _one_line(message: str) -> None:
    assert "\n" not in message.strip() and "Traceback" not in message


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["torch", "pickle"])
def test_payload_is_live(tmp_path, kind):
    """The planted file really runs code when unpickled: the refusals below are not vacuous."""
    marker = tmp_path / "marker"
    path = write_payload(tmp_path / "p.pt", marker, kind)
    code = f"import torch; torch.load({str(path)!r}, weights_only=False)"
    subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, timeout=120)
    assert marker.exists()


@pytest.mark.parametrize("kind", ["torch", "pickle"])
def test_bc_checkpoint_payload_is_refused_by_the_multimodal_loader(tmp_path, kind):
    marker = tmp_path / "marker"
    run_dir = make_run(tmp_path / "run")
    write_payload(run_dir / "checkpoint.pt", marker, kind)
    with pytest.raises(CheckpointError) as err:
        load_policy(run_dir)
    _one_line(str(err.value))
    assert f"checkpoint {run_dir / 'checkpoint.pt'} cannot be read safely" in str(err.value)
    assert not marker.exists()


@pytest.mark.parametrize("kind", ["torch", "pickle"])
def test_round_policy_payload_is_refused_by_the_checkpoint_loader(tmp_path, kind):
    marker = tmp_path / "marker"
    run_dir = make_run(tmp_path / "multirun" / "0", algo="dagger", rounds=[0, 1])
    policies = run_dir / "interactive" / "policies"
    write_payload(policies / "round_000.pt", marker, kind)
    write_payload(policies / "round_001.pt", marker, kind)
    checkpoints = load_checkpoints(tmp_path / "multirun")
    assert [c.round for c in checkpoints] == [0, 1]
    for c in checkpoints:
        with pytest.raises(CheckpointError) as err:
            c.policy()
        _one_line(str(err.value))
        assert f"round policy {c.path} cannot be read safely" in str(err.value)
    assert not marker.exists()


def test_wrong_but_safe_files_are_refused_in_one_line(tmp_path):
    run_dir = make_run(tmp_path / "run")
    path = run_dir / "checkpoint.pt"
    path.write_bytes(os.urandom(256))
    with pytest.raises(CheckpointError, match="cannot be read safely"):
        load_policy(run_dir)
    torch.save({"step": 3}, path)
    with pytest.raises(CheckpointError, match="has no 'policy' entry: it is not a BC checkpoint"):
        load_policy(run_dir)
    torch.save({"policy": {"nope": torch.zeros(2)}}, path)
    with pytest.raises(CheckpointError, match="does not match the run's policy"):
        load_policy(run_dir)


def test_a_saved_bc_checkpoint_still_loads(tmp_path):
    from torchrl_il.envs import make_env
    from torchrl_il.policies.backbones import policy_from_config

    run_dir = make_run(tmp_path / "run")
    cfg = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    env = make_env(TASK)
    policy = policy_from_config(cfg, env.observation_spec["observation"], env.action_spec)
    torch.save({"policy": policy.state_dict(), "step": 1}, run_dir / "checkpoint.pt")
    loaded = load_policy(run_dir)
    for (name, a), b in zip(policy.state_dict().items(), loaded.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, msg=name)


@pytest.mark.slow
def test_checkpoint_payload_through_the_multimodal_script(tmp_path):
    """``scripts/multimodal.py unimodal DIR --episodes 1`` refuses the planted checkpoint in one line."""
    marker = tmp_path / "marker"
    run_dir = make_run(tmp_path / "multirun" / "0", cfg=run_config(**{"eval.episodes": 1}))
    write_payload(run_dir / "checkpoint.pt", marker, "torch")
    line = multimodal_script_error(tmp_path / "multirun")
    assert re.fullmatch(r"error: checkpoint .*checkpoint\.pt cannot be read safely: .*", line)
    assert not marker.exists()


def multimodal_script_error(multirun: Path) -> str:
    """``scripts/multimodal.py unimodal MULTIRUN --episodes 1``: asserts status 2 and one line, and returns it."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "multimodal.py"), "unimodal",
                           str(multirun), "--episodes", "1"],
                          cwd=multirun.parent, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    return lines[0]


def test_no_unsafe_load_in_the_sources():
    """No source reads a torch file but as weights only, and nothing is unpickled."""
    unsafe = re.compile(r"weights_only\s*=\s*False|\bpickle\.loads?\(|\bcPickle\b|\bdill\.loads?\(")
    torch_load = re.compile(r"\btorch\.load\(")
    found = []
    for folder in ("torchrl_il", "scripts"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for number, line in enumerate(path.read_text().splitlines(), 1):
                if unsafe.search(line) or (torch_load.search(line) and "weights_only=True" not in line):
                    found.append(f"{rel}:{number}: {line.strip()}")
    assert not found, "\n".join(found)
    # The library's own readers go through the one helper.
    for rel in ("torchrl_il/analysis/checkpoints.py", "torchrl_il/analysis/multimodal.py",
                "torchrl_il/experts/learned.py"):
        assert not torch_load.search((ROOT / rel).read_text()), rel
