"""Data and checkpoint folders with a planted pickle: loading them never runs it.

Each payload, when unpickled, creates a marker file. The tests first show, where a
library of ours builds on one that would, that TorchRL's or tensordict's own loader
does run it (so that the test means something), then that ours refuses the folder
in one line or reads it without opening the pickle, and that the marker never appears.
"""

import json
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from torchrl_il import keys
from torchrl_il.algorithms.gail import GAILTrainer
from torchrl_il.trainers import SACSettings, SoftActorCritic
from torchrl_il.data import DatasetError, RoundStore, load_demonstrations
from torchrl_il.data.demonstrations import spec_summary
from torchrl_il.envs import make_env
from torchrl_il.io import CheckpointError
from torchrl_il.loggers import MetricLogger

ROOT = Path(__file__).resolve().parents[2]
TASK = "point_mass_easy"
SETTINGS = SACSettings(total_steps=64, init_random_steps=64, num_envs=2, frames_per_batch=32, batch_size=16,
                       num_cells=[16, 16], buffer_size=100, eval_every=0, checkpoint_every=0, progress=False,
                       compile=False)


class _Payload:
    """Unpickling this creates ``marker``: what a malicious file would do, harmlessly."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _plant(path: Path, marker: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(_Payload(marker), protocol=2))


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})


def _transitions(episodes: int = 2, steps: int = 20) -> TensorDict:
    n = episodes * steps
    g = torch.Generator().manual_seed(0)
    return TensorDict({
        keys.OBSERVATION: torch.randn(n, 4, generator=g),
        keys.ACTION: torch.rand(n, 2, generator=g) * 2 - 1,
        keys.EXPERT_ACTION: torch.rand(n, 2, generator=g) * 2 - 1,
        keys.EPISODE: torch.arange(episodes).repeat_interleave(steps),
        keys.NEXT: TensorDict({keys.OBSERVATION: torch.randn(n, 4, generator=g),
                               keys.REWARD: torch.rand(n, 1, generator=g)}, [n]),
    }, [n])


def _format1_dataset(path: Path, data: TensorDict) -> Path:
    """A dataset folder as the earlier version wrote it: TorchRL's ``dumps`` layout with ``prefetch.pkl``."""
    buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(data.shape[0], scratch_dir=path / "buffer" / "storage"))
    buffer.extend(data.clone())
    buffer.dumps(path / "buffer")
    metadata = {"format_version": 1, "task": TASK, "expert": "scripted", "specs": spec_summary(make_env(TASK)),
                "episodes": int(data.get(keys.EPISODE).unique().numel()), "transitions": data.shape[0]}
    (path / "metadata.json").write_text(json.dumps(metadata))
    return path


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "PAYLOAD_RAN"
    yield path
    assert not path.exists(), "a planted pickle was executed"


# -- (a) a dataset's buffer/prefetch.pkl ------------------------------------------------------


@pytest.mark.slow
def test_torchrl_and_tensordict_loaders_run_planted_pickles(tmp_path):
    """The premise: TorchRL's ``ReplayBuffer.loads`` unpickles ``buffer/prefetch.pkl``, and
    ``TensorDict.load_memmap`` (as TorchRL's storage calls it) a non-tensor entry's ``pickle.pkl``."""
    first, second = _format1_dataset(tmp_path / "a", _transitions()), _format1_dataset(tmp_path / "b", _transitions())
    _plant(first / "buffer" / "prefetch.pkl", tmp_path / "RAN_PREFETCH")
    _plant_non_tensor_entry(second / "buffer" / "storage", tmp_path / "RAN_PICKLE_PKL")
    proc = _python(f"""
        from tensordict import TensorDict
        from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
        try:  # the payload runs while unpickling; what it returns is then refused
            TensorDictReplayBuffer(storage=LazyMemmapStorage(40)).loads({str(first / 'buffer')!r})
        except TypeError:
            pass
        TensorDict.load_memmap({str(second / 'buffer' / 'storage')!r})
    """)
    assert (tmp_path / "RAN_PREFETCH").exists(), proc.stderr[-2000:]
    assert (tmp_path / "RAN_PICKLE_PKL").exists(), proc.stderr[-2000:]


def test_prefetch_pickle_is_not_opened_by_load_demonstrations(tmp_path, marker):
    data = _transitions()
    path = _format1_dataset(tmp_path / "ds", data)
    _plant(path / "buffer" / "prefetch.pkl", marker)
    loaded = load_demonstrations(path, task=TASK, env=make_env(TASK))
    assert (loaded.data == data).all()


@pytest.mark.slow
def test_prefetch_pickle_is_not_opened_by_the_train_script(tmp_path, marker):
    path = _format1_dataset(tmp_path / "ds", _transitions())
    _plant(path / "buffer" / "prefetch.pkl", marker)
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train.py"), f"data.path={path}", f"env={TASK}", "algo=bc",
         "data.num_demos=1", "data.val_episodes=1", "train.steps=2", "train.batch_size=4", "eval.episodes=1",
         "logger=none", "train.progress=false", f"hydra.run.dir={out}"],
        capture_output=True, text=True, timeout=240, cwd=tmp_path,
        env={**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"},
    )
    # The format-1 dataset is read from its tensors alone: the run proceeds without the payload.
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((out / "results.json").read_text())["data"]["demo_episodes"] == 1


# -- (b) a pickle.pkl named by a storage's meta.json -----------------------------------------


def _plant_non_tensor_entry(storage: Path, marker: Path) -> None:
    """A non-tensor entry whose data tensordict keeps in ``pickle.pkl``, as its ``meta.json`` says."""
    meta = json.loads((storage / "meta.json").read_text())
    meta["label"] = {"type": "NonTensorStack"}
    (storage / "meta.json").write_text(json.dumps(meta))
    (storage / "label").mkdir()
    (storage / "label" / "meta.json").write_text(json.dumps({
        "_type": "<class 'tensordict.tensorclass.NonTensorStack'>", "stack_dim": 0, "device": "cpu",
        "data": "pickle.pkl"}))
    _plant(storage / "label" / "pickle.pkl", marker)


def test_pickle_pkl_of_a_storage_entry_is_refused_unread(tmp_path, marker):
    path = _format1_dataset(tmp_path / "ds", _transitions())
    _plant_non_tensor_entry(path / "buffer" / "storage", marker)
    with pytest.raises(DatasetError, match=r"buffer/storage/meta.json: entry label is a NonTensorStack, not a "
                                           r"tensor \(non-tensor entries are refused unread\)"):
        load_demonstrations(path)


# -- (c) a round folder ----------------------------------------------------------------------


def test_round_folder_pickles_are_not_opened(tmp_path, marker):
    root = tmp_path / "interactive"
    data = _transitions()
    round_dir = _format1_dataset(root / "rounds" / "round_000", data)
    meta = json.loads((round_dir / "metadata.json").read_text())
    (round_dir / "metadata.json").write_text(json.dumps({**meta, "round": 0}))
    _plant(round_dir / "buffer" / "prefetch.pkl", marker)
    with RoundStore(root, metadata={"task": TASK}) as store:
        assert (store.aggregate(1) == data).all()
        _plant_non_tensor_entry(round_dir / "buffer" / "storage", marker)
        with pytest.raises(DatasetError, match="entry label is a NonTensorStack"):
            store.aggregate(1)
        _plant(root / "state.pt", marker)
        with pytest.raises(CheckpointError, match="interactive run state .*state.pt cannot be read safely"):
            store.load_state()


# -- (d) and (e) the SAC and GAIL replay_buffer/prefetch.pkl and checkpoint.pt --------------


def _sac(run_dir):
    return SoftActorCritic("pendulum_swingup", SETTINGS, run_dir, MetricLogger(None))


def _gail(run_dir):
    demos = TensorDict({keys.OBSERVATION: torch.randn(20, 3), keys.EXPERT_ACTION: torch.rand(20, 1)}, [20])
    return GAILTrainer("pendulum_swingup", SETTINGS, run_dir, MetricLogger(None), demonstrations=demos,
                       disc_num_cells=(16, 16))


def _saved(make, run_dir):
    trainer = make(run_dir)
    trainer.buffer.extend(TensorDict({keys.OBSERVATION: torch.randn(30, 3), keys.ACTION: torch.rand(30, 1)}, [30]))
    return trainer.save()


@pytest.mark.parametrize("make", [_sac, _gail], ids=["sac", "gail"])
def test_replay_buffer_prefetch_pickle_is_refused_unread(tmp_path, marker, make):
    path = _saved(make, tmp_path / "run")
    _plant(path.parent / "replay_buffer" / "prefetch.pkl", marker)
    with pytest.raises(CheckpointError, match="old pickled layout .*remove .*to start afresh"):
        make(tmp_path / "run").load()


@pytest.mark.parametrize("make", [_sac, _gail], ids=["sac", "gail"])
@pytest.mark.parametrize("how", ["pickle", "torch.save"])
def test_checkpoint_replaced_by_a_pickle_is_refused_unread(tmp_path, marker, make, how):
    path = _saved(make, tmp_path / "run")
    if how == "pickle":
        _plant(path, marker)
    else:
        torch.save({"task": "pendulum_swingup", "steps": _Payload(marker)}, path)
    with pytest.raises(CheckpointError, match=r"SAC checkpoint .*checkpoint.pt cannot be read safely.*"
                                              r"remove .*to start afresh"):
        make(tmp_path / "run").load()


@pytest.mark.slow
@pytest.mark.parametrize("planted", ["checkpoint.pt", "replay_buffer/prefetch.pkl"])
def test_gail_resume_through_the_train_script_never_unpickles(tmp_path, marker, planted):
    """``scripts/train.py algo=gail`` resuming a run folder with a planted pickle: one line or a clean run."""
    run_dir = tmp_path / "run"
    args = ["env=pendulum_swingup", "algo=gail", "algo.env_steps=64", "algo.init_random_steps=32",
            "algo.frames_per_batch=32", "algo.eval_every=64", "algo.checkpoint_every=32", "env.num_envs=2",
            "data.num_demos=1", "data.val_episodes=0", "eval.episodes=1", "eval.sample=false", "logger=none",
            "train.batch_size=16", "policy.num_cells=[16,16]", "algo.critic_num_cells=[16,16]",
            "algo.disc_num_cells=[16,16]", "algo.buffer_size=200", f"hydra.run.dir={run_dir}"]
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"} | {"OMP_NUM_THREADS": "1"}
    script = [sys.executable, str(ROOT / "scripts" / "train.py"), *args]
    first = subprocess.run([*script, "algo.env_steps=32"], cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    (run_dir / "results.json").unlink()  # as if killed after its checkpoint
    _plant(run_dir / "gail" / planted, marker)
    proc = subprocess.run(script, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    if proc.returncode:
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode == 2 and len(lines) == 1 and "gail" in lines[0], proc.stderr[-2000:]
        assert not (run_dir / "results.json").exists()
    assert not marker.exists()
