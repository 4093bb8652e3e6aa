"""SAC and GAIL checkpoints: weights-only, the replay buffer as checked tensor files, and an exact round trip."""

import json
import shutil

import pytest
import torch
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.algorithms.gail import GAILTrainer
from torchrl_il.trainers import SACSettings
from torchrl_il.trainers import SoftActorCritic
from torchrl_il.data import DatasetError
from torchrl_il.io import CheckpointError
from torchrl_il.loggers import MetricLogger

SETTINGS = SACSettings(total_steps=96, init_random_steps=32, num_envs=2, frames_per_batch=32, batch_size=16,
                       num_cells=[16, 16], buffer_size=80, eval_every=0, checkpoint_every=0, progress=False,
                       compile=False)


def _trained(tmp_path, name="run"):
    trainer = SoftActorCritic("pendulum_swingup", SETTINGS, tmp_path / name, MetricLogger(None),
                         evaluate=lambda actor: {"return_mean": 1.5, "episodes": 1})
    trainer.train()
    trainer.evaluate()
    return trainer


def _fresh(tmp_path, name="run"):
    return SoftActorCritic("pendulum_swingup", SETTINGS, tmp_path / name, MetricLogger(None))


def _assert_same(a, b):
    assert (a.steps, a.updates, a.train_s, a.history) == (b.steps, b.updates, b.train_s, b.history)
    for (k, x), (_, y) in zip(a.loss.state_dict().items(), b.loss.state_dict().items(), strict=True):
        torch.testing.assert_close(x, y, msg=k)
    torch.testing.assert_close(a.optimizer.state_dict()["state"], b.optimizer.state_dict()["state"])
    assert a.best_actor_state.keys() == b.best_actor_state.keys()
    for k in a.best_actor_state:
        torch.testing.assert_close(a.best_actor_state[k], b.best_actor_state[k])
    assert len(a.buffer) == len(b.buffer) and a.buffer._writer.state_dict() == b.buffer._writer.state_dict()
    assert (a.buffer.storage._storage[: len(a.buffer)] == b.buffer.storage._storage[: len(b.buffer)]).all()


def test_save_load_round_trip(tmp_path):
    trainer = _trained(tmp_path)
    assert len(trainer.buffer) == 80 and trainer.buffer._writer.state_dict()["_write_count"] == 96  # wrapped
    path = trainer.save()
    torch.load(path, weights_only=True)  # everything in it is weights-only loadable
    buffer = path.parent / "replay_buffer"
    assert json.loads((buffer / "metadata.json").read_text())["steps"] == 96
    assert not list(buffer.rglob("*.pkl")) and not (path.parent / "replay_buffer.next").exists()
    rng = torch.get_rng_state()
    restored = _fresh(tmp_path)
    restored.load()
    _assert_same(trainer, restored)
    assert torch.equal(torch.get_rng_state(), rng)
    # The restored buffer goes on as the original would.
    extra = TensorDict({k: v[:5] for k, v in trainer.buffer.storage._storage.items()}, [5])
    trainer.buffer.extend(extra.exclude("index").clone())
    restored.buffer.extend(extra.exclude("index").clone())
    assert (trainer.buffer.storage._storage == restored.buffer.storage._storage).all()


def test_gail_round_trip(tmp_path):
    demos = TensorDict({keys.OBSERVATION: torch.randn(50, 3), keys.EXPERT_ACTION: torch.rand(50, 1)}, [50])

    def make():
        return GAILTrainer("pendulum_swingup", SETTINGS, tmp_path, MetricLogger(None), demonstrations=demos,
                           disc_num_cells=(16, 16))

    trainer = make()
    trainer.buffer.extend(TensorDict({keys.OBSERVATION: torch.randn(40, 3), keys.ACTION: torch.rand(40, 1)}, [40]))
    trainer.discriminator_step()
    trainer.best_actor_state = {"w": torch.ones(2)}
    trainer.save()
    restored = make()
    restored.load()
    assert restored.disc_updates == trainer.disc_updates and restored.last_disc == trainer.last_disc
    for (k, x), (_, y) in zip(trainer.disc_loss.state_dict().items(), restored.disc_loss.state_dict().items(),
                              strict=True):
        torch.testing.assert_close(x, y, msg=k)
    assert (restored.buffer.storage._storage[:40] == trainer.buffer.storage._storage[:40]).all()


def test_a_kill_between_checkpoint_and_buffer_swap_resumes(tmp_path):
    trainer = _trained(tmp_path)
    path = trainer.save()
    # As if killed after the checkpoint was written, before the new buffer was swapped in.
    shutil.move(path.parent / "replay_buffer", path.parent / "replay_buffer.next")
    restored = _fresh(tmp_path)
    restored.load()
    _assert_same(trainer, restored)
    assert (path.parent / "replay_buffer").is_dir() and not (path.parent / "replay_buffer.next").exists()


def test_a_buffer_from_another_step_is_refused(tmp_path):
    trainer = _trained(tmp_path)
    path = trainer.save()
    meta_file = path.parent / "replay_buffer" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps({**meta, "steps": 64}))
    with pytest.raises(DatasetError, match="no replay buffer beside .*checkpoint.pt was taken at its step 96 "
                                           r"\(found steps \[64\]\)"):
        _fresh(tmp_path).load()


def test_a_corrupt_buffer_is_refused(tmp_path):
    path = _trained(tmp_path).save()
    obs = path.parent / "replay_buffer" / "tensors" / "observation.memmap"
    obs.write_bytes(obs.read_bytes()[:-8])
    with pytest.raises(DatasetError, match=r"observation.memmap \(key observation\) is truncated"):
        _fresh(tmp_path).load()


def test_a_stale_buffer_temporary_is_removed_by_the_next_save(tmp_path):
    trainer = _trained(tmp_path)
    stale = tmp_path / "run" / ".replay_buffer.next.zz9k1ll3"
    stale.mkdir(parents=True)
    trainer.save()
    assert not stale.exists()


def test_old_pickled_layout_is_refused_with_advice(tmp_path):
    trainer = _trained(tmp_path)
    path = trainer.save()
    shutil.rmtree(path.parent / "replay_buffer")
    trainer.buffer.dumps(path.parent / "replay_buffer")  # what the earlier version wrote
    with pytest.raises(CheckpointError, match="written in the old pickled layout .*: remove .*checkpoint.pt and "
                                              ".*replay_buffer to start afresh"):
        _fresh(tmp_path).load()
