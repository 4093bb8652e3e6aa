"""A LeRobot v3 folder written by ``lerobot`` 0.4.4 itself: the project reads it, and its export has its layout.

``tests/fixtures/lerobot_v3/cartpole_balance`` was written by ``lerobot``'s own
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize`` in an
environment of its own (``make_fixture.py`` there names the versions: lerobot 0.4.4,
datasets 4.8.5, pyarrow 27.0.0, pandas 3.1.2, numpy 2.3.5); ``cartpole_balance.json``
beside it holds the values written. ``lerobot`` itself does not install beside the
project's pins, so these tests never import it.
"""

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from torchrl_il import keys
from torchrl_il.data import DemoDataset, load_demonstrations, save_demonstrations
from torchrl_il.data.interchange import detect_format, export_dataset
from torchrl_il.data.lerobot_format import QUANTILES, read_lerobot
from torchrl_il.envs import make_env

TASK = "cartpole_balance"
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "lerobot_v3"
FIXTURE = FIXTURES / TASK
EXPECTED = json.loads((FIXTURES / f"{TASK}.json").read_text())
#: Statistics computed as LeRobot computes them (the quantiles: see test_stats_match_but_the_quantiles),
#: equal to float32 precision: LeRobot reduces a float32 feature in float32, the project in float64.
EXACT_STATS = ("min", "max", "mean", "std", "count")


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHRL_IL_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def env():
    return make_env(TASK)


@pytest.fixture
def exported(env, tmp_path):
    """The project's export of the fixture's dataset, read in and saved in the project's own format.

    Without the label entry the import adds (``expert_action``, here the action itself), as
    a demonstration dataset of a scripted expert is: an export without ``action.executed``.
    """
    loaded = load_demonstrations(FIXTURE, task=TASK, env=env)
    loaded = DemoDataset(loaded.data.exclude(keys.EXPERT_ACTION), loaded.metadata)
    native = save_demonstrations(loaded, tmp_path / "native")
    return export_dataset(native, "lerobot", tmp_path / "lerobot")


def _expected(name):
    return np.asarray(EXPECTED[name], dtype=np.float32)


def _ends():
    return np.cumsum(EXPECTED["lengths"]) - 1


def test_the_reader_gives_the_values_lerobot_wrote():
    assert detect_format(FIXTURE) == "lerobot"
    columns, metadata = read_lerobot(FIXTURE)
    assert np.array_equal(columns["observation"], _expected("observation"))
    assert np.array_equal(columns["next_observation"], _expected("next_observation"))
    assert columns["action"].shape == (16, 1) and np.array_equal(columns["action"], _expected("action"))
    assert np.array_equal(columns["reward"], _expected("reward"))
    assert columns["episode"].tolist() == np.repeat([0, 1, 2], EXPECTED["lengths"]).tolist()
    assert np.flatnonzero(columns["truncated"]).tolist() == _ends().tolist() and not columns["terminated"].any()
    assert metadata["specs"] == {"observation_shape": [5], "action_shape": [1]}


def test_the_loader_checks_it_against_the_task(env):
    loaded = load_demonstrations(FIXTURE, task=TASK, env=env)
    data = loaded.data
    assert loaded.num_episodes == 3 and data.shape == (16,)
    assert np.array_equal(data.get(keys.OBSERVATION).numpy(), _expected("observation"))
    assert np.array_equal(data.get((keys.NEXT, keys.OBSERVATION)).numpy(), _expected("next_observation"))
    assert np.array_equal(data.get(keys.ACTION).numpy(), _expected("action"))
    assert np.array_equal(data.get((keys.NEXT, keys.REWARD)).numpy().reshape(-1), _expected("reward"))
    ends = np.flatnonzero(data.get((keys.NEXT, keys.TRUNCATED)).numpy().reshape(-1))
    assert ends.tolist() == _ends().tolist()


def _files(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def _schema(file: Path) -> dict[str, str]:
    return {field.name: str(field.type) for field in pq.read_schema(file)}


def test_the_export_has_lerobots_files_and_parquet_schemas(exported):
    """Same files, same columns of the same arrow types, same rows.

    The one difference: lerobot's data file carries ``datasets``' own schema metadata
    (``"huggingface"``), which lerobot rebuilds from ``info.json``'s features when it
    reads; the project writes none.
    """
    assert _files(exported) == _files(FIXTURE)
    for rel in _files(FIXTURE):
        if rel.endswith(".parquet"):
            assert _schema(exported / rel) == _schema(FIXTURE / rel), rel
    data = "data/chunk-000/file-000.parquet"
    assert set(pq.read_schema(FIXTURE / data).metadata) == {b"huggingface"}
    assert pq.read_schema(exported / data).metadata is None
    assert pq.read_table(exported / data).to_pydict() == pq.read_table(FIXTURE / data).to_pydict()
    tasks = "meta/tasks.parquet"
    assert pq.read_table(exported / tasks).to_pydict() == pq.read_table(FIXTURE / tasks).to_pydict()
    index = [json.loads(pq.read_schema(root / tasks).metadata[b"pandas"])["index_columns"]
             for root in (exported, FIXTURE)]
    assert index[0] == index[1] == ["__index_level_0__"]  # pandas reads the task back as the index


def test_info_json_matches_field_by_field(exported):
    """Every key lerobot writes, with its value; the project adds its own metadata under ``"torchrl_il"``."""
    ours = json.loads((exported / "meta" / "info.json").read_text())
    theirs = json.loads((FIXTURE / "meta" / "info.json").read_text())
    assert set(ours) == set(theirs) | {"torchrl_il"}
    for key, value in theirs.items():
        assert ours[key] == value, key
    assert ours["features"] == theirs["features"]  # dtype, shape and names of each feature


def test_episodes_metadata_matches_field_by_field(exported):
    """Episode index, tasks, length, file and row positions equal; per-episode stats as in stats.json."""
    rel = "meta/episodes/chunk-000/file-000.parquet"
    ours, theirs = pq.read_table(exported / rel).to_pydict(), pq.read_table(FIXTURE / rel).to_pydict()
    assert set(ours) == set(theirs)
    for name, value in theirs.items():
        if not name.startswith("stats/"):
            assert ours[name] == value, name
        elif name.rsplit("/", 1)[1] in EXACT_STATS:
            assert np.allclose(np.asarray(ours[name], float), np.asarray(value, float), rtol=1e-6, atol=1e-6), name
    assert theirs["length"] == EXPECTED["lengths"] and theirs["tasks"] == [[TASK]] * 3


def test_stats_match_but_the_quantiles(exported):
    """``meta/stats.json``: the same features and statistics; min, max, mean, std and count equal.

    The allowed difference: the quantiles (``q01`` ... ``q99``). lerobot estimates them
    from a histogram of 5000 bins per episode and averages them over episodes weighted
    by length; the project writes the exact quantiles of the whole dataset. Both lie
    within the feature's range.
    """
    ours = json.loads((exported / "meta" / "stats.json").read_text())
    theirs = json.loads((FIXTURE / "meta" / "stats.json").read_text())
    assert set(ours) == set(theirs)
    for feature, stats in theirs.items():
        assert set(ours[feature]) == set(stats) == {*EXACT_STATS, *QUANTILES}, feature
        for name in EXACT_STATS:
            assert ours[feature][name] == pytest.approx(stats[name], rel=1e-6, abs=1e-6), (feature, name)
        low, high = np.asarray(stats["min"], dtype=float), np.asarray(stats["max"], dtype=float)
        for name in QUANTILES:
            for q in (ours[feature][name], stats[name]):
                assert np.all(low - 1e-6 <= np.asarray(q)) and np.all(np.asarray(q) <= high + 1e-6), (feature, name)
