"""Datasets in the shared formats: project -> Minari / LeRobot v3 -> project, bit for bit, and refusals."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from torchrl_il import keys
from torchrl_il.collectors import collect_demonstrations
from torchrl_il.config.schemas import DataConfig
from torchrl_il.data import DatasetError, DatasetMismatchError, DemoDataset, load_demonstrations, save_demonstrations
from torchrl_il.data.aggregation import RoundStore
from torchrl_il.data.interchange import FORMATS, detect_format, export_dataset, source_hash
from torchrl_il.data.minari_format import minari_dataset_path
from torchrl_il.data.sources import CORRECTIVE, ROLLOUT, tag_round
from torchrl_il.envs import make_env
from torchrl_il.experts import make_expert
from torchrl_il.instantiate import ConfigError

ROOT = Path(__file__).resolve().parents[2]
TASK = "cartpole_balance"
#: What a learner and the episode structure read: kept bit for bit through both formats.
EXACT = (keys.OBSERVATION, (keys.NEXT, keys.OBSERVATION), keys.ACTION, keys.EXPERT_ACTION, keys.EPISODE,
         (keys.NEXT, keys.REWARD), (keys.NEXT, keys.TERMINATED), (keys.NEXT, keys.TRUNCATED))
MINARI_ID = "cartpole_balance-expert-v0"


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHRL_IL_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def demos():
    expert = make_expert(TASK, action_spec=make_env(TASK).action_spec)
    return collect_demonstrations(TASK, expert, 3, seed=7, num_envs=3)


@pytest.fixture(scope="module")
def env():
    return make_env(TASK)


@pytest.fixture
def native(demos, tmp_path):
    return save_demonstrations(demos, tmp_path / "ds")


def _exported(native, tmp_path, fmt):
    out = tmp_path / "minari" / MINARI_ID if fmt == "minari" else tmp_path / "lerobot"
    return export_dataset(native, fmt, out)


def _assert_same(a, b, names=EXACT):
    for key in names:
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y), key


@pytest.mark.parametrize("fmt", ["minari", "lerobot"])
def test_round_trip_is_bit_identical_and_checked_like_a_native_dataset(demos, native, tmp_path, env, fmt):
    out = _exported(native, tmp_path, fmt)
    assert detect_format(out) == fmt
    loaded = load_demonstrations(out, task=TASK, env=env)
    _assert_same(demos.data, loaded.data)
    assert loaded.metadata["task"] == TASK and loaded.metadata["expert"] == "scripted"
    assert loaded.metadata["specs"] == demos.metadata["specs"] and loaded.num_episodes == 3
    assert loaded.metadata["converted_from"]["format"] == fmt


def test_minari_reads_the_export_with_its_own_api(demos, native, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    _exported(native, tmp_path, "minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    dataset = minari.load_dataset(MINARI_ID)
    assert dataset.total_episodes == 3 and dataset.total_steps == len(demos)
    episode = demos.data.get(keys.EPISODE)
    for i, ep in enumerate(dataset.iterate_episodes()):
        rows = demos.data[episode == i]
        assert np.array_equal(ep.observations[:-1], rows.get(keys.OBSERVATION).numpy())
        assert np.array_equal(ep.observations[-1], rows.get((keys.NEXT, keys.OBSERVATION))[-1].numpy())
        assert np.array_equal(ep.actions, rows.get(keys.EXPERT_ACTION).numpy())
        assert np.array_equal(ep.truncations, rows.get((keys.NEXT, keys.TRUNCATED)).reshape(-1).numpy())
        assert np.array_equal(ep.infos["executed_action"][:-1], rows.get(keys.ACTION).numpy())


def test_torchrl_opens_the_export_offline(demos, native, tmp_path, monkeypatch):
    from torchrl.data.datasets.minari_data import MinariExperienceReplay

    _exported(native, tmp_path, "minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    replay = MinariExperienceReplay(MINARI_ID, batch_size=8, root=tmp_path / "torchrl", load_from_local_minari=True)
    stored = replay[:]
    assert stored.shape == (len(demos),)
    assert stored.get("action").shape == demos.data.get(keys.EXPERT_ACTION).shape
    assert stored.get(("next", "observation")).shape == demos.data.get((keys.NEXT, keys.OBSERVATION)).shape
    assert stored.get(("info", "executed_action")).shape == demos.data.get(keys.ACTION).shape
    assert stored.get(("next", "truncated")).shape == (len(demos), 1)  # the values: the xfail below


@pytest.mark.xfail(strict=True, reason="TorchRL 0.14.1's local Minari reader ends with td.memmap_like(...), "
                                       "which allocates the layout without copying the values (zeros)")
def test_torchrl_reads_the_export_values(demos, native, tmp_path, monkeypatch):
    from torchrl.data.datasets.minari_data import MinariExperienceReplay

    _exported(native, tmp_path, "minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    replay = MinariExperienceReplay(MINARI_ID, batch_size=8, root=tmp_path / "torchrl", load_from_local_minari=True)
    assert torch.equal(replay[:].get("observation"), demos.data.get(keys.OBSERVATION))


def test_lerobot_layout(demos, native, tmp_path):
    out = _exported(native, tmp_path, "lerobot")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == pytest.approx(100.0)  # 0.01 s control step
    assert info["total_episodes"] == 3 and info["total_frames"] == len(demos)
    assert info["features"]["observation.state"] == {"dtype": "float32", "shape": [5], "names": None}
    assert info["torchrl_il"]["task"] == TASK
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    assert data.column("episode_index").to_pylist() == demos.data.get(keys.EPISODE).tolist()
    assert data.column("frame_index").to_pylist()[998:1002] == [998, 999, 0, 1]
    assert data.column("timestamp").to_pylist()[1] == pytest.approx(0.01)
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert episodes["dataset_from_index"] == [0, 1000, 2000] and episodes["length"] == [1000] * 3
    assert episodes["tasks"] == [[TASK]] * 3
    tasks = pq.read_table(out / "meta" / "tasks.parquet")  # a pandas frame indexed by the task, as LeRobot's
    assert tasks.to_pydict() == {"task_index": [0], "__index_level_0__": [TASK]}
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert stats["action"]["count"] == [len(demos)] and len(stats["observation.state"]["mean"]) == 5


def _run_folder(demos, tmp_path):
    """An interactive run's rounds: demonstrations, then relabelled rollouts and corrective labels."""
    first = demos.data[demos.data.get(keys.EPISODE) == 0].clone()
    second = demos.data[demos.data.get(keys.EPISODE) >= 1].clone()
    second.set(keys.ACTION, -second.get(keys.ACTION))  # the learner executed something else
    second.set(keys.SOURCE, torch.full((second.shape[0],), ROLLOUT))
    corrective = demos.data[:4].clone()
    corrective.set(keys.SOURCE, torch.full((4,), CORRECTIVE))
    corrective.set(keys.EPISODE, torch.full((4,), 1))
    root = tmp_path / "run" / "interactive"
    with RoundStore(root, metadata={"task": TASK, "expert": "scripted", "algo": "dagger",
                                    "specs": demos.metadata["specs"]}) as store:
        rounds = [tag_round(first, 0, 0), tag_round(torch.cat([second, corrective]), 1, 1)]
        for i, transitions in enumerate(rounds):
            store.write_round(i, transitions)
        store.commit({"round": 2})
    return tmp_path / "run", torch.cat(rounds)


@pytest.mark.parametrize("fmt", ["minari", "lerobot"])
def test_interactive_rounds_keep_labels_executed_actions_rounds_and_sources(demos, tmp_path, env, fmt):
    run, expected = _run_folder(demos, tmp_path)
    out = export_dataset(run, fmt, tmp_path / "out" / MINARI_ID)
    loaded = load_demonstrations(out, task=TASK, env=env)
    # The corrective labels' run ends neither terminated nor truncated: exported as a truncation.
    _assert_same(expected, loaded.data, (*[k for k in EXACT if k != (keys.NEXT, keys.TRUNCATED)], keys.ROUND,
                                         keys.SOURCE))
    truncated = expected.get((keys.NEXT, keys.TRUNCATED)).clone()
    truncated[-1] = True
    assert torch.equal(loaded.data.get((keys.NEXT, keys.TRUNCATED)), truncated)
    assert not torch.equal(loaded.data.get(keys.ACTION), loaded.data.get(keys.EXPERT_ACTION))
    assert loaded.metadata["algo"] == "dagger" and loaded.num_episodes == 3


def test_a_dataset_without_labels_trains_on_its_actions(demos, tmp_path, env):
    bare = save_demonstrations(DemoDataset(demos.data.exclude(keys.EXPERT_ACTION), demos.metadata), tmp_path / "ds")
    loaded = load_demonstrations(export_dataset(bare, "lerobot", tmp_path / "lr"), task=TASK, env=env)
    assert torch.equal(loaded.data.get(keys.EXPERT_ACTION), demos.data.get(keys.ACTION))
    assert torch.equal(loaded.data.get(keys.ACTION), demos.data.get(keys.ACTION))


def test_converted_once_and_again_when_the_source_changes(native, tmp_path, env):
    out = _exported(native, tmp_path, "minari")
    load_demonstrations(out, task=TASK, env=env)
    cached = sorted((tmp_path / "cache" / "datasets").iterdir())
    assert [p.name for p in cached] == [f"minari-{source_hash(out)}"]
    stamp = (cached[0] / "metadata.json").stat().st_mtime_ns
    load_demonstrations(out, task=TASK, env=env)
    assert (cached[0] / "metadata.json").stat().st_mtime_ns == stamp  # read from the cache, not converted again
    with h5py.File(out / "data" / "main_data.hdf5", "r+") as f:
        f["episode_0"]["observations"][0, 0] += 1.0
    changed = load_demonstrations(out, task=TASK, env=env)
    assert len(list((tmp_path / "cache" / "datasets").iterdir())) == 2
    assert changed.data.get(keys.OBSERVATION)[0, 0] != load_demonstrations(native).data.get(keys.OBSERVATION)[0, 0]


def test_cache_off_still_converts_and_checks(native, tmp_path, env, monkeypatch):
    monkeypatch.setenv("TORCHRL_IL_CACHE", "off")
    loaded = load_demonstrations(_exported(native, tmp_path, "lerobot"), task=TASK, env=env)
    assert loaded.num_episodes == 3


def test_a_local_minari_id(native, tmp_path, env, monkeypatch):
    _exported(native, tmp_path, "minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert minari_dataset_path(MINARI_ID) == tmp_path / "minari" / MINARI_ID
    assert load_demonstrations(minari_dataset_path(MINARI_ID), format="minari", env=env).num_episodes == 3
    with pytest.raises(ValueError, match="not a Minari dataset id"):
        minari_dataset_path("../elsewhere")


def test_data_config_checks_format_and_id():
    assert DataConfig.FORMATS == FORMATS
    DataConfig.check({"format": "minari", "id": MINARI_ID, "num_demos": 1, "val_episodes": 0})
    with pytest.raises(ConfigError, match="unknown data.format 'hdf5'; valid choices: auto, native, minari, lerobot"):
        DataConfig.check({"format": "hdf5"})
    with pytest.raises(ConfigError, match="needs data.format=minari"):
        DataConfig.check({"format": "auto", "id": MINARI_ID})
    with pytest.raises(ConfigError, match="give one of them"):
        DataConfig.check({"format": "minari", "id": MINARI_ID, "path": "x"})


def _one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("fmt", ["minari", "lerobot"])
def test_another_task_is_refused_in_one_line(native, tmp_path, fmt):
    out = _exported(native, tmp_path, fmt)
    with pytest.raises(DatasetMismatchError) as err:
        load_demonstrations(out, task="point_mass_easy", env=make_env("point_mass_easy"))
    assert _one_line(err) == f"dataset {out} was collected on task '{TASK}', not 'point_mass_easy'"
    with pytest.raises(DatasetMismatchError, match=r"observation_shape=\[5\], the task has \[4\]"):
        load_demonstrations(out, env=make_env("point_mass_easy"))


def _h5(out: Path):
    return h5py.File(out / "data" / "main_data.hdf5", "r+")


def _drop_h5(out: Path, episode: str, name: str) -> None:
    with _h5(out) as f:
        del f[episode][name]


def _parquet(out: Path, edit) -> None:
    file = out / "data" / "chunk-000" / "file-000.parquet"
    pq.write_table(edit(pq.read_table(file)), file)


def _truncate(path: Path) -> None:
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2)


@pytest.mark.parametrize(("fmt", "damage", "message"), [
    ("minari", lambda o: _drop_h5(o, "episode_1", "actions"), "episode_1 has no 'actions' entry"),
    ("minari", lambda o: _truncate(o / "data" / "main_data.hdf5"), "main_data.hdf5 cannot be read"),
    ("minari", lambda o: (o / "data" / "metadata.json").unlink(), "Minari metadata .* is missing"),
    ("lerobot", lambda o: _parquet(o, lambda t: t.drop_columns(["action"])), "has no 'action' column"),
    ("lerobot", lambda o: _parquet(o, lambda t: t.drop_columns(["episode_index"])), "no 'episode_index' column"),
    ("lerobot", lambda o: _truncate(o / "data" / "chunk-000" / "file-000.parquet"), "file-000.parquet cannot be read"),
])
def test_missing_fields_and_truncated_files_are_refused_in_one_line(native, tmp_path, fmt, damage, message):
    out = _exported(native, tmp_path, fmt)
    damage(out)
    with pytest.raises(DatasetError, match=message) as err:
        load_demonstrations(out, task=TASK)
    _one_line(err)


def test_non_finite_values_and_strings_are_refused(native, tmp_path):
    out = _exported(native, tmp_path, "minari")
    with _h5(out) as f:
        f["episode_2"]["observations"][5, 1] = np.inf
    with pytest.raises(DatasetError, match=r"\(key observation\) holds 1 non-finite entries") as err:
        load_demonstrations(out, task=TASK)
    _one_line(err)
    with _h5(out) as f:
        del f["episode_0"]["actions"]
        f["episode_0"].create_dataset("actions", data=["left"] * 1000)
    with pytest.raises(DatasetError, match="episode_0/actions holds object values .refused: only plain numeric"):
        load_demonstrations(out, task=TASK)


@pytest.mark.slow
def test_bc_trains_end_to_end_on_an_exported_minari_dataset(native, tmp_path):
    out = tmp_path / "minari" / MINARI_ID
    env = {"OMP_NUM_THREADS": "1", "TORCHRL_IL_CACHE": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    export = subprocess.run([sys.executable, str(ROOT / "scripts" / "export_dataset.py"), str(native),
                             "--format", "minari", "--out", str(out)], capture_output=True, text=True, env=env)
    assert export.returncode == 0, export.stderr
    assert export.stderr.strip() == f"wrote {out} (minari) from {native}"
    refused = subprocess.run([sys.executable, str(ROOT / "scripts" / "export_dataset.py"), str(native),
                              "--format", "minari", "--out", str(out)], capture_output=True, text=True, env=env)
    assert refused.returncode == 2 and refused.stderr.strip().splitlines() == [
        f"error: {out} already exists; remove it or choose another --out"]
    train = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train.py"), f"env={TASK}", f"data.path={out}", "data.num_demos=2",
         "data.val_episodes=1", "train.steps=20", "eval.episodes=1", "eval.round_episodes=1", "logger=none",
         "train.progress=false", f"hydra.run.dir={tmp_path / 'run'}"],
        capture_output=True, text=True, env=env, cwd=ROOT)
    assert train.returncode == 0, train.stderr[-2000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["data"]["expert_labels"] == 2000  # two demonstrations of 1000 steps
    assert results["config"]["data"]["path"] == str(out)


def test_minari_export_to_a_relative_folder(native, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = export_dataset(native, "minari", Path("relative") / MINARI_ID)
    assert (tmp_path / "relative" / MINARI_ID / "data" / "main_data.hdf5").is_file()
    assert load_demonstrations(out, task=TASK).num_episodes == 3
    with pytest.raises(ValueError, match="named by its id, name-v<version>"):
        export_dataset(native, "minari", Path("relative") / "no_version")


def test_the_new_data_keys_keep_older_runs_config_hash():
    from torchrl_il.sweeps import config_hash

    before = {"data": {"num_demos": 10, "path": None}, "seed": 0}
    assert config_hash({"data": {**before["data"], "format": "auto", "id": None}, "seed": 0}) == config_hash(before)
    assert config_hash({"data": {**before["data"], "format": "minari", "id": MINARI_ID}, "seed": 0}) \
        != config_hash(before)


def _with_reference_scores(out: Path, low: float = -10.0, high: float = 990.0) -> Path:
    """A local Minari dataset with Minari's reference scores, as a dataset made with an eval env carries them."""
    meta_file = out / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta.update(ref_min_score=low, ref_max_score=high)
    meta_file.write_text(json.dumps(meta))
    return out


def test_minari_reference_scores_are_carried_through_the_conversion_and_back(native, tmp_path, env):
    out = _with_reference_scores(_exported(native, tmp_path, "minari"))
    dataset = load_demonstrations(out, format="minari", env=env)
    assert dataset.metadata["reference_scores"] == {"min": -10.0, "max": 990.0}
    again = export_dataset(save_demonstrations(dataset, tmp_path / "converted"), "minari",
                           tmp_path / "again" / MINARI_ID)
    meta = json.loads((again / "data" / "metadata.json").read_text())
    assert (meta["ref_min_score"], meta["ref_max_score"]) == (-10.0, 990.0)
    assert load_demonstrations(again, format="minari", env=env).metadata["reference_scores"]["max"] == 990.0


@pytest.mark.parametrize("scores", [{}, {"ref_max_score": 990.0}, {"ref_min_score": 5.0, "ref_max_score": 5.0},
                                    {"ref_min_score": "low", "ref_max_score": 990.0}])
def test_a_dataset_without_usable_reference_scores_has_none(native, tmp_path, env, scores):
    out = _exported(native, tmp_path, "minari")
    meta_file = out / "data" / "metadata.json"
    meta_file.write_text(json.dumps({**json.loads(meta_file.read_text()), **scores}))
    assert "reference_scores" not in load_demonstrations(out, format="minari", env=env).metadata


def test_results_report_the_datasets_normalized_score_beside_the_normalized_return(native, tmp_path):
    from hydra import compose, initialize

    from torchrl_il.config import register_configs
    from torchrl_il.experiment import run

    out = _with_reference_scores(_exported(native, tmp_path, "minari"))
    register_configs()
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[f"env={TASK}", f"data.path={out}", "data.num_demos=2",
                                           "data.val_episodes=1", "train.steps=5", "eval.episodes=2",
                                           "eval.round_episodes=1", "logger=none", "train.progress=false",
                                           "eval.background=never"])
    results = run(cfg, tmp_path / "run")
    score = results["eval"]["dataset_normalized_score"]
    assert score == pytest.approx(100 * (results["eval"]["return_mean"] + 10.0) / 1000.0)
    assert "normalized_return" in results["eval"]
    assert results["data"]["reference_scores"] == {"min": -10.0, "max": 990.0}
    plain = _exported(native, tmp_path / "plain", "minari")
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[f"env={TASK}", f"data.path={plain}", "data.num_demos=2",
                                           "data.val_episodes=1", "train.steps=5", "eval.episodes=2",
                                           "eval.round_episodes=1", "logger=none", "train.progress=false",
                                           "eval.background=never"])
    assert "dataset_normalized_score" not in run(cfg, tmp_path / "run_plain")["eval"]
