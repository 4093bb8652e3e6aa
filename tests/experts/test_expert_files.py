"""``expert.path`` accepts only an exported expert: anything else is refused in one line, unread.

Through the entry point (``scripts/train.py expert=learned expert.path=...``): a pickle
payload, random bytes, a BC checkpoint, metadata missing fields, another task's
expert. Each ends with status 2 and one ``error:`` line naming the file and what a
valid expert file is, and the payload's marker never appears.
"""

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_il.envs import make_env
from torchrl_il.experts.learned import EXPERT_FORMAT, ExpertFileError, LearnedExpert, learned_expert_path

ROOT = Path(__file__).resolve().parents[2]
TASK = "cheetah_run"
pytestmark = pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")


class _Payload:
    """Unpickling this opens (creates) the marker file: code taken from a file ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _shipped_metadata(task: str = TASK) -> dict:
    return json.loads(learned_expert_path(task).with_suffix(".json").read_text())


def _bc_checkpoint(path: Path) -> None:
    """What ``BCTrainer.save`` writes: the policy's and the optimizer's state, and the step."""
    from torchrl_il.policies import make_gaussian_policy

    env = make_env(TASK)
    policy = make_gaussian_policy(env.observation_spec["observation"], env.action_spec, num_cells=[8, 8])
    optimizer = torch.optim.Adam(policy.parameters())
    torch.save({"policy": policy.state_dict(), "optimizer": optimizer.state_dict(), "step": 3}, path)


def plant(folder: Path, case: str, marker: Path) -> Path:
    """The ``expert.path`` of a case, with the shipped metadata beside it unless the case is the metadata."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{TASK}.pt"
    meta = _shipped_metadata()
    if case == "payload":
        torch.save({"0.weight": _Payload(marker)}, path)
    elif case == "pickle":
        path.write_bytes(pickle.dumps(_Payload(marker)))
    elif case == "random bytes":
        path.write_bytes(os.urandom(4096))
    elif case == "bc checkpoint":
        _bc_checkpoint(path)
    elif case == "json missing fields":
        shutil.copy(learned_expert_path(TASK), path)
        meta = {k: v for k, v in meta.items() if k not in ("obs_dim", "num_cells")}
    elif case == "no json":
        shutil.copy(learned_expert_path(TASK), path)
        meta = None
    elif case == "other task":
        path = folder / "walker_walk.pt"
        shutil.copy(learned_expert_path("walker_walk"), path)
        meta = _shipped_metadata("walker_walk")
    if meta is not None:
        path.with_suffix(".json").write_text(json.dumps(meta))
    return path


EXPECTED = {
    "payload": "cannot be read safely: it holds objects other than tensors and numbers",
    "pickle": "cannot be read safely",
    "random bytes": "cannot be read safely",
    "bc checkpoint": "it is a torch file but not an actor's state dict of tensors",
    "json missing fields": f"its metadata {TASK}.json lacks obs_dim, num_cells",
    "no json": f"no metadata {TASK}.json beside the expert weights",
    "other task": "was trained on task 'walker_walk', not 'cheetah_run'",
}
CASES = list(EXPECTED)


@pytest.mark.parametrize("case", CASES)
def test_learned_expert_refuses_the_file(tmp_path, case):
    marker = tmp_path / "marker"
    path = plant(tmp_path / "expert", case, marker)
    with pytest.raises(FileNotFoundError if case == "no json" else ValueError) as err:
        LearnedExpert(make_env(TASK).action_spec, task=TASK, path=path)
    message = str(err.value)
    assert "\n" not in message and str(path) in message and EXPECTED[case] in message
    if case != "other task":
        assert EXPERT_FORMAT in message
    assert not marker.exists()


def test_metadata_of_the_wrong_type_is_refused(tmp_path):
    path = plant(tmp_path / "expert", "json missing fields", tmp_path / "marker")
    meta = _shipped_metadata()
    for edit, message in (
        ({"num_cells": "256"}, "num_cells in cheetah_run.json must be a list of positive integers, got '256'"),
        ({"obs_dim": -1}, "obs_dim in cheetah_run.json must be a positive integer, got -1"),
        ({"format_version": 99}, "has format_version 99, this library reads 1"),
    ):
        path.with_suffix(".json").write_text(json.dumps({**meta, **edit}))
        with pytest.raises(ExpertFileError, match=message):
            LearnedExpert(make_env(TASK).action_spec, task=TASK, path=path)
    path.with_suffix(".json").write_text("{not json")
    with pytest.raises(ExpertFileError, match="is not valid JSON"):
        LearnedExpert(make_env(TASK).action_spec, task=TASK, path=path)
    path.with_suffix(".json").write_text("[1, 2]")
    with pytest.raises(ExpertFileError, match="is not a JSON object"):
        LearnedExpert(make_env(TASK).action_spec, task=TASK, path=path)


def test_a_copied_shipped_expert_still_loads(tmp_path):
    path = tmp_path / f"{TASK}.pt"
    shutil.copy(learned_expert_path(TASK), path)
    shutil.copy(learned_expert_path(TASK).with_suffix(".json"), path.with_suffix(".json"))
    expert = LearnedExpert(make_env(TASK).action_spec, task=TASK, path=path)
    assert expert.metadata["task"] == TASK


@pytest.mark.slow
@pytest.mark.parametrize("case", ["payload", "random bytes", "bc checkpoint", "json missing fields", "other task"])
def test_train_refuses_the_expert_path_in_one_line(tmp_path, case):
    marker = tmp_path / "marker"
    path = plant(tmp_path / "expert", case, marker)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    env.pop("HYDRA_FULL_ERROR", None)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train.py"), f"env={TASK}", "expert=learned",
         f"expert.path={path}", "logger=none", "train.steps=1", "data.num_demos=1", "data.val_episodes=0",
         "eval.episodes=1", "train.progress=false", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert lines[0].startswith("error: ") and str(path) in lines[0] and EXPECTED[case] in lines[0]
    assert not marker.exists()
    assert not (tmp_path / "run" / "results.json").exists()
