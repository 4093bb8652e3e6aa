"""Datasets on disk: what is loaded is what was saved, and anything else is refused in one line."""

import hashlib
import json
import shutil
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from torchrl_il import keys
from torchrl_il.data import DatasetError, DemoDataset, RoundStore, load_demonstrations, save_demonstrations

SPECS = {"observation_shape": [4], "action_shape": [2], "action_low": [-1.0, -1.0], "action_high": [1.0, 1.0]}


def _transitions(episodes=(0, 0, 0, 1, 1, 1), seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    n = len(episodes)
    return TensorDict({
        keys.OBSERVATION: torch.randn(n, 4, generator=g),
        keys.ACTION: torch.randn(n, 2, generator=g),
        keys.EXPERT_ACTION: torch.randn(n, 2, generator=g),
        keys.EPISODE: torch.tensor(episodes),
        keys.IS_INIT: torch.zeros(n, 1, dtype=torch.bool),
        keys.NEXT: TensorDict({
            keys.OBSERVATION: torch.randn(n, 4, generator=g),
            keys.REWARD: torch.randn(n, 1, generator=g),
            keys.DONE: torch.zeros(n, 1, dtype=torch.bool),
        }, [n]),
    }, [n])


def _metadata(data, **extra) -> dict:
    episodes = int(data.get(keys.EPISODE).unique().numel()) if data.shape[0] else 0
    return {"task": "point_mass_easy", "expert": "scripted", "specs": SPECS, "episodes": episodes,
            "transitions": data.shape[0], **extra}


def _save(tmp_path, data=None, name="ds") -> Path:
    data = _transitions() if data is None else data
    return save_demonstrations(DemoDataset(data, _metadata(data)), tmp_path / name)


def _save_format1(path: Path, data: TensorDict) -> Path:
    """The layout of format 1, written as the earlier version wrote it (TorchRL's ``dumps``)."""
    buffer = TensorDictReplayBuffer(storage=LazyMemmapStorage(data.shape[0], scratch_dir=path / "buffer" / "storage"))
    buffer.extend(data.clone())
    buffer.dumps(path / "buffer")
    (path / "metadata.json").write_text(json.dumps({"format_version": 1, **_metadata(data)}))
    return path


def _edit_metadata(path: Path, edit) -> None:
    meta = json.loads((path / "metadata.json").read_text())
    edit(meta)
    (path / "metadata.json").write_text(json.dumps(meta))


def _entry(meta: dict, key) -> dict:
    key = [key] if isinstance(key, str) else list(key)
    return next(e for e in meta["tensors"] if e["key"] == key)


def _fingerprint(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_size, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


# -- what loads ---------------------------------------------------------------------------


def test_format_2_round_trip_writes_no_pickle(tmp_path):
    data = _transitions()
    path = _save(tmp_path, data)
    meta = json.loads((path / "metadata.json").read_text())
    assert meta["format_version"] == 2 and meta["transitions"] == 6 and meta["episodes"] == 2
    obs = _entry(meta, keys.OBSERVATION)
    assert obs == {"key": ["observation"], "file": "observation.memmap", "shape": [6, 4], "dtype": "float32",
                   "bytes": 96, "xxh3_128": obs["xxh3_128"]} and len(obs["xxh3_128"]) == 32
    assert _entry(meta, (keys.NEXT, keys.REWARD))["file"] == "next.reward.memmap"
    assert not [p for p in path.rglob("*") if p.suffix in (".pkl", ".pickle")]
    loaded = load_demonstrations(path, task="point_mass_easy")
    assert (loaded.data == data).all()
    assert set(loaded.data.keys(True, True)) == set(data.keys(True, True))
    assert "tensors" not in loaded.metadata and loaded.metadata["expert"] == "scripted"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_format_1_folder_loads_without_opening_its_pickle(tmp_path):
    data = _transitions()
    path = _save_format1(tmp_path / "old", data)
    assert (path / "buffer" / "prefetch.pkl").is_file()
    (path / "buffer" / "prefetch.pkl").write_bytes(b"not a pickle at all")  # would fail if opened
    loaded = load_demonstrations(path, task="point_mass_easy")
    assert (loaded.data == data).all()
    assert "index" not in loaded.data.keys()  # TorchRL's bookkeeping entry is left out
    # Saved again, it is format 2.
    again = save_demonstrations(loaded, tmp_path / "new")
    assert json.loads((again / "metadata.json").read_text())["format_version"] == 2
    assert (load_demonstrations(again).data == data).all()


def test_a_loaded_truncated_dataset_leaves_every_file_unchanged(tmp_path):
    for path in (_save(tmp_path), _save_format1(tmp_path / "old", _transitions())):
        obs = next(path.rglob("observation.memmap"))
        with open(obs, "r+b") as f:
            f.truncate(40)
        before = _fingerprint(path)
        with pytest.raises(DatasetError, match="is truncated: 40 bytes, shape \\[6, 4\\] of float32 needs 96"):
            load_demonstrations(path)
        assert _fingerprint(path) == before


# -- what is refused ----------------------------------------------------------------------


def test_invalid_metadata_json(tmp_path):
    path = _save(tmp_path)
    (path / "metadata.json").write_text("{ not json")
    with pytest.raises(DatasetError, match=r"dataset metadata .*metadata.json is not valid JSON"):
        load_demonstrations(path)


@pytest.mark.parametrize("field", ["specs", "transitions", "episodes", "task", "tensors", "format_version"])
def test_missing_metadata_field(tmp_path, field):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: m.pop(field))
    with pytest.raises(DatasetError, match=f"metadata.json lacks the field {field}"):
        load_demonstrations(path)


def test_unknown_format_version(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: m.update(format_version=3))
    with pytest.raises(DatasetError, match="format_version 3 is not one of 1, 2"):
        load_demonstrations(path)


def test_inflated_transitions(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: m.update(transitions=60))
    with pytest.raises(DatasetError, match="key action has 6 rows, the metadata says 60 transitions"):
        load_demonstrations(path)


def test_inflated_transitions_format_1(tmp_path):
    path = _save_format1(tmp_path / "old", _transitions())
    _edit_metadata(path, lambda m: m.update(transitions=60))
    with pytest.raises(DatasetError, match="says 60 transitions, .*storage_metadata.json holds 6"):
        load_demonstrations(path)


def test_inflated_episodes(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: m.update(episodes=5))
    with pytest.raises(DatasetError, match="episode.memmap \\(key episode\\) holds 2 episodes, the metadata says 5"):
        load_demonstrations(path)


def test_observation_size_disagrees_with_specs(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: m["specs"].update(observation_shape=[5]))
    with pytest.raises(DatasetError, match=r"observation.memmap \(key observation\) holds float32 of shape \[4\] "
                                           r"per transition, .*observation_shape=\[5\]"):
        load_demonstrations(path)


def test_empty_dataset(tmp_path):
    data = _transitions()[:0]
    path = save_demonstrations(DemoDataset(data, _metadata(data)), tmp_path / "ds")
    with pytest.raises(DatasetError, match="holds no transitions"):
        load_demonstrations(path)


def test_corrupted_tensor_table(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: _entry(m, keys.ACTION).pop("dtype"))
    with pytest.raises(DatasetError, match="metadata.json: tensor table entry 0 lacks dtype"):
        load_demonstrations(path)
    _edit_metadata(path, lambda m: m.update(tensors="garbage"))
    with pytest.raises(DatasetError, match="the tensor table is missing, empty or not a list"):
        load_demonstrations(path)


def test_corrupted_storage_metadata_format_1(tmp_path):
    path = _save_format1(tmp_path / "old", _transitions())
    (path / "buffer" / "storage" / "next" / "meta.json").write_bytes(b"\x00\xff garbage")
    with pytest.raises(DatasetError, match=r"storage metadata .*buffer/storage/next/meta.json is not valid JSON"):
        load_demonstrations(path)


def test_oversized_file(tmp_path):
    path = _save(tmp_path)
    with open(path / "tensors" / "expert_action.memmap", "ab") as f:
        f.write(b"\0" * 8)
    with pytest.raises(DatasetError, match=r"expert_action.memmap \(key expert_action\) is oversized: 56 bytes"):
        load_demonstrations(path)


def test_missing_tensor_file(tmp_path):
    path = _save(tmp_path)
    (path / "tensors" / "next.reward.memmap").unlink()
    with pytest.raises(DatasetError, match=r"next.reward.memmap \(key next.reward\) is missing"):
        load_demonstrations(path)


def test_file_not_in_the_table(tmp_path):
    path = _save(tmp_path)
    (path / "tensors" / "extra.memmap").write_bytes(b"\0" * 4)
    with pytest.raises(DatasetError, match="holds files its table in .* does not list: extra.memmap"):
        load_demonstrations(path)


def test_table_naming_a_file_outside_the_folder(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: _entry(m, keys.ACTION).update(file="../metadata.json"))
    with pytest.raises(DatasetError, match="key action names an invalid file '../metadata.json'"):
        load_demonstrations(path)


def test_shape_mismatch(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: _entry(m, keys.OBSERVATION).update(shape=[6, 2, 2]))
    with pytest.raises(DatasetError, match=r"holds float32 of shape \[2, 2\] per transition"):
        load_demonstrations(path)


def test_dtype_mismatch(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: _entry(m, keys.OBSERVATION).update(dtype="int32"))
    with pytest.raises(DatasetError, match=r"\(key observation\) holds int32 of shape \[4\]"):
        load_demonstrations(path)
    _edit_metadata(path, lambda m: _entry(m, keys.OBSERVATION).update(dtype="object"))
    with pytest.raises(DatasetError, match="key observation has dtype 'object', not one of float16"):
        load_demonstrations(path)


def test_checksum_mismatch(tmp_path):
    path = _save(tmp_path)
    file = path / "tensors" / "observation.memmap"
    raw = bytearray(file.read_bytes())
    raw[5] ^= 0xFF
    file.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"observation.memmap \(key observation\) fails its checksum"):
        load_demonstrations(path)


def test_episode_ids_not_contiguous(tmp_path):
    path = _save(tmp_path, _transitions(episodes=(0, 1, 0, 1, 0, 1)))
    with pytest.raises(DatasetError, match=r"episode ids are not contiguous \(2 episodes in 6 separate runs\)"):
        load_demonstrations(path)


def test_episode_ids_out_of_range(tmp_path):
    path = _save(tmp_path, _transitions(episodes=(3, 3, 3, 4, 4, 4)))
    with pytest.raises(DatasetError, match="episode ids run from 3 to 4, expected 0 to 1"):
        load_demonstrations(path)


def test_random_bytes_in_episode_file_format_1(tmp_path):
    path = _save_format1(tmp_path / "old", _transitions())
    file = path / "buffer" / "storage" / "episode.memmap"
    file.write_bytes(bytes(torch.randint(0, 256, (48,), generator=torch.Generator().manual_seed(1),
                                         dtype=torch.uint8).tolist()))
    with pytest.raises(DatasetError, match=r"episode.memmap \(key episode\)"):
        load_demonstrations(path)


@pytest.mark.parametrize("key", [keys.OBSERVATION, keys.EXPERT_ACTION, keys.ACTION, (keys.NEXT, keys.OBSERVATION)])
def test_non_finite_observations_or_labels(tmp_path, key):
    data = _transitions()
    values = data.get(key).clone()
    values[0, 0], values[2, 1], values[4, 0] = float("nan"), float("inf"), float("-inf")
    data.set(key, values)
    path = _save(tmp_path, data)
    name = ".".join([key] if isinstance(key, str) else key)
    with pytest.raises(DatasetError, match=rf"{name}.memmap \(key {name}\) holds 3 non-finite entries"):
        load_demonstrations(path)


def test_non_tensor_entry_in_format_1_storage(tmp_path):
    path = _save_format1(tmp_path / "old", _transitions())
    meta_file = path / "buffer" / "storage" / "meta.json"
    meta = json.loads(meta_file.read_text())
    meta["label"] = {"type": "NonTensorStack"}
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="entry label is a NonTensorStack, not a tensor"):
        load_demonstrations(path)


def test_every_refusal_is_one_line(tmp_path):
    path = _save(tmp_path)
    _edit_metadata(path, lambda m: m.update(transitions=60))
    with pytest.raises(DatasetError) as err:
        load_demonstrations(path)
    assert "\n" not in str(err.value) and isinstance(err.value, ValueError)


# -- temporary folders and rounds ---------------------------------------------------------


def test_stale_temporary_of_a_killed_write_is_removed(tmp_path):
    stale = tmp_path / ".ds.k1ll3d_x"
    (stale / "tensors").mkdir(parents=True)
    keep = tmp_path / ".other.abcdefgh"
    keep.mkdir()
    _save(tmp_path)
    assert not stale.exists() and keep.exists()


def test_round_folders_are_checked_datasets(tmp_path):
    with RoundStore(tmp_path / "run", metadata={"task": "point_mass_easy", "specs": SPECS}) as store:
        stale = store.round_path(1).with_name(".round_001.abcd1234")
        stale.mkdir(parents=True)
        store.write_round(0, _transitions())
        store.write_round(1, _transitions(episodes=(2, 2, 3, 3, 3, 3), seed=1))
        store.write_round(2, _transitions()[:0])  # a round that labelled nothing
        assert not stale.exists()
        assert store.aggregate(3).shape == (12,)
        meta = json.loads((store.round_path(1) / "metadata.json").read_text())
        assert meta["format_version"] == 2 and meta["round"] == 1 and meta["episodes"] == 2
        obs = store.round_path(1) / "tensors" / "observation.memmap"
        obs.write_bytes(obs.read_bytes()[:-4])
        with pytest.raises(DatasetError, match=r"round_001/tensors/observation.memmap \(key observation\) "
                                               r"is truncated"):
            store.aggregate(3)
        shutil.rmtree(store.round_path(1))
        with pytest.raises(DatasetError, match="round folder .*round_001 is missing or incomplete"):
            store.aggregate(3)


def test_round_state_is_read_as_weights_only(tmp_path):
    with RoundStore(tmp_path / "run") as store:
        store.commit({"round": 2, "records": [{"eval": {"return": 1.0}}]})
        assert store.load_state() == {"round": 2, "records": [{"eval": {"return": 1.0}}]}
        (tmp_path / "run" / "state.pt").write_bytes(b"garbage")
        with pytest.raises(ValueError, match="interactive run state .*state.pt cannot be read safely"):
            store.load_state()
