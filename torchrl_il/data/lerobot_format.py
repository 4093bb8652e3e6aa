"""LeRobot v3 datasets: parquet data files and the metadata LeRobot v3 reads, written and read with pyarrow.

Layout of a dataset folder::

    meta/info.json                              codebase_version v3.0, fps, features, path templates
    meta/stats.json                             per feature: mean, std, min, max, count
    meta/tasks.parquet                          task (the index) -> task_index
    meta/episodes/chunk-000/file-000.parquet    per episode: length, tasks, rows in the data file
    data/chunk-000/file-000.parquet             one row per step

A row holds ``observation.state`` (the state observation), ``action`` (the training
target: the expert's label where there is one), ``next.observation.state``,
``next.reward``, ``next.terminated``, ``next.truncated``, ``next.done``, the index
columns ``episode_index``, ``frame_index``, ``index``, ``timestamp`` (``frame_index /
fps``, ``fps`` the task's agent steps per second) and ``task_index``, and the
project's other per-step entries where the dataset has them (``action.executed``,
``episode``, ``round``, ``source``, ``expert_acted``). ``info.json`` keeps the project's
metadata (task, expert, specs) under ``"torchrl_il"``. Files, column names and arrow
types are those ``lerobot`` 0.4.4 writes (``tests/fixtures/lerobot_v3``): a feature of
shape ``[1]`` is a scalar column, a longer one a fixed-size list.

Reading takes numeric columns only, as arrays (a string or object column is refused);
nothing read runs code.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from torchrl_il.data.steps import segment_starts
from torchrl_il.data.tensor_files import DatasetError, atomic_folder, read_json

__all__ = ["CODEBASE_VERSION", "INFO_FILE", "is_lerobot_dataset", "read_lerobot", "write_lerobot"]

CODEBASE_VERSION = "v3.0"
INFO_FILE = Path("meta") / "info.json"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
#: column of the per-step columns (:mod:`~torchrl_il.data.steps`) -> LeRobot feature name.
FEATURES = {
    "observation": "observation.state",
    "action": "action",
    "next_observation": "next.observation.state",
    "reward": "next.reward",
    "terminated": "next.terminated",
    "truncated": "next.truncated",
    "executed_action": "action.executed",
    "episode": "episode",
    "round": "round",
    "source": "source",
    "expert_acted": "expert_acted",
}
#: The columns of :mod:`~torchrl_il.data.steps` that are ``[N, size]`` whatever their size.
_VECTORS = ("observation", "next_observation", "action", "executed_action")
_REQUIRED = ("observation.state", "action", "episode_index", "frame_index")


def is_lerobot_dataset(path: str | Path) -> bool:
    """Whether ``path`` is a LeRobot dataset folder (it holds ``meta/info.json``)."""
    return (Path(path) / INFO_FILE).is_file()


def _feature(values: np.ndarray) -> dict:
    shape = list(values.shape[1:]) or [1]
    return {"dtype": str(values.dtype) if values.dtype != bool else "bool", "shape": shape, "names": None}


def _arrow(values: np.ndarray):
    import pyarrow as pa

    if values.ndim == 1 or values.shape[1:] == (1,):  # LeRobot keeps a feature of shape [1] as a scalar column
        return pa.array(values.reshape(len(values)))
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


#: The quantiles LeRobot's statistics hold, by name.
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def _stats(values: np.ndarray) -> dict:
    """LeRobot's statistics of a feature: min and max in its own dtype, the rest as floats.

    The quantiles are exact (LeRobot estimates them from a histogram of 5000 bins).
    """
    kept = values.reshape(len(values), -1)
    v = kept.astype(np.float64)
    stats = {"min": kept.min(0).tolist(), "max": kept.max(0).tolist(), "mean": v.mean(0).tolist(),
             "std": v.std(0).tolist(), "count": [len(values)]}
    stats.update({name: np.quantile(v, q, axis=0).tolist() for name, q in QUANTILES.items()})
    return stats


def _episode_stats(table: dict[str, np.ndarray], starts: np.ndarray, lengths: np.ndarray) -> dict:
    """The ``stats/<feature>/<statistic>`` columns of LeRobot's episodes file: one list per episode."""
    import pyarrow as pa

    columns = {}
    for name, values in table.items():
        episodes = [_stats(values[a:a + n]) for a, n in zip(starts, lengths)]
        kind = pa.bool_() if values.dtype == bool else pa.int64() if values.dtype.kind in "iu" else pa.float64()
        for stat in episodes[0]:
            element = kind if stat in ("min", "max") else pa.int64() if stat == "count" else pa.float64()
            columns[f"stats/{name}/{stat}"] = pa.array([e[stat] for e in episodes], type=pa.list_(element))
    return columns


def _tasks_table(task: str):
    """LeRobot's tasks file: a pandas frame of ``task_index`` indexed by the task, as pandas writes it."""
    import pyarrow as pa

    index = "__index_level_0__"
    pandas_meta = {"index_columns": [index], "column_indexes": [], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
         "metadata": None},
        {"name": None, "field_name": index, "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
        "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__}}
    table = pa.table({"task_index": pa.array([0], type=pa.int64()), index: pa.array([task], type=pa.large_string())})
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})


def write_lerobot(columns: dict[str, np.ndarray], out: str | Path, *, metadata: dict, fps: float) -> Path:
    """Writes the columns of :func:`~torchrl_il.data.steps.step_columns` as the LeRobot v3 folder ``out``.

    Each run of one episode id is a LeRobot episode (a corrective label an episode of
    one frame). Written into a temporary folder renamed into place.

    Args:
        columns: the per-step columns.
        out: the folder to create.
        metadata: the project's metadata (task, expert, specs), kept in ``info.json``.
        fps: agent steps per second (the task's control timestep, with its action repeat).

    Raises:
        FileExistsError: ``out`` exists.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    fps = round(float(fps), 9)
    fps = int(fps) if fps.is_integer() else fps  # LeRobot's datasets record whole rates
    n = len(columns["observation"])
    starts = segment_starts(columns["episode"])
    lengths = np.diff(np.append(starts, n))
    episode_index = np.repeat(np.arange(len(starts), dtype=np.int64), lengths)
    frame_index = np.arange(n, dtype=np.int64) - np.repeat(starts, lengths)
    table = {FEATURES[name]: values for name, values in columns.items() if name in FEATURES}
    table["next.done"] = columns["terminated"] | columns["truncated"]
    table.update(timestamp=(frame_index / fps).astype(np.float32), frame_index=frame_index,
                 episode_index=episode_index, index=np.arange(n, dtype=np.int64),
                 task_index=np.zeros(n, dtype=np.int64))
    task = str(metadata.get("task"))
    with atomic_folder(out) as tmp:
        data_file = tmp / DATA_PATH.format(chunk_index=0, file_index=0)
        data_file.parent.mkdir(parents=True)
        pq.write_table(pa.table({k: _arrow(v) for k, v in table.items()}), data_file)
        episodes_file = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_file.parent.mkdir(parents=True)
        zeros = pa.array(np.zeros(len(starts), dtype=np.int64))
        pq.write_table(pa.table({
            "episode_index": pa.array(np.arange(len(starts), dtype=np.int64)),
            "tasks": pa.array([[task]] * len(starts), type=pa.list_(pa.string())),
            "length": pa.array(lengths.astype(np.int64)),
            "data/chunk_index": zeros, "data/file_index": zeros,
            "dataset_from_index": pa.array(starts.astype(np.int64)),
            "dataset_to_index": pa.array((starts + lengths).astype(np.int64)),
            **_episode_stats(table, starts, lengths),
            "meta/episodes/chunk_index": zeros, "meta/episodes/file_index": zeros,
        }), episodes_file)
        pq.write_table(_tasks_table(task), tmp / "meta" / "tasks.parquet")
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": "dm_control", "total_episodes": len(starts),
            "total_frames": n, "total_tasks": 1, "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": fps, "splits": {"train": f"0:{len(starts)}"},
            "data_path": DATA_PATH, "video_path": None,
            "features": {name: _feature(values) for name, values in table.items()},
            "torchrl_il": metadata,
        }
        (tmp / INFO_FILE).write_text(json.dumps(info, indent=2))
        (tmp / "meta" / "stats.json").write_text(json.dumps({k: _stats(v) for k, v in table.items()}, indent=2))
    return Path(out)


def _column(table, name: str, where: Path) -> np.ndarray:
    import pyarrow as pa

    column = table.column(name).combine_chunks()
    values, width = column, None
    if pa.types.is_fixed_size_list(column.type) or pa.types.is_list(column.type):
        values = column.flatten()
        width = len(values) // max(len(column), 1) if len(column) else 0
        if pa.types.is_list(column.type) and len(values) != width * len(column):
            raise DatasetError(f"LeRobot file {where}: column {name!r} holds rows of different sizes")
    if not (pa.types.is_floating(values.type) or pa.types.is_integer(values.type)
            or pa.types.is_boolean(values.type)) or column.null_count or values.null_count:
        raise DatasetError(f"LeRobot file {where}: column {name!r} holds {column.type} values "
                           f"(refused: only plain numeric columns are read)")
    array = values.to_numpy(zero_copy_only=False)
    return array.reshape(len(column), width) if width is not None else array


def _single_task(path: Path) -> str | None:
    """The task of a folder of one task, from ``meta/tasks.parquet`` (its index, as LeRobot writes it)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path / "meta" / "tasks.parquet")
    except (pa.ArrowException, OSError):
        return None
    for name in ("__index_level_0__", "task"):
        if name in table.column_names and table.num_rows == 1:
            task = table.column(name)[0].as_py()
            return task if isinstance(task, str) else None
    return None


def read_lerobot(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """The per-step columns and metadata of a LeRobot v3 folder.

    Reads every data file ``info.json``'s ``data_path`` names (``data/chunk-*/file-*.parquet``)
    in order. Without a ``next.observation.state`` column the next observations are the
    following frames of each episode (the last frame's next observation repeats it);
    without an ``episode`` column the episodes are ``episode_index``.

    Returns:
        ``(columns, metadata)``: the columns of :mod:`~torchrl_il.data.steps`, and the
        project's metadata from ``info.json`` where it has it, else the specs from its
        ``observation.state`` and ``action`` features (``task`` unknown).

    Raises:
        DatasetError: ``info.json`` is missing or of another version, a data file is
            missing or unreadable (truncated, not parquet), a column is missing or not numeric.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    info = read_json(path / INFO_FILE, what="LeRobot info")
    version = info.get("codebase_version")
    if not isinstance(version, str) or not version.startswith("v3"):
        raise DatasetError(f"LeRobot info {path / INFO_FILE}: codebase_version {version!r} is not v3.x "
                           f"(the only LeRobot layout read)")
    files = sorted((path / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetError(f"LeRobot dataset {path} has no data files (data/chunk-*/file-*.parquet)")
    tables = []
    for file in files:
        try:
            tables.append(pq.read_table(file))
        except (pa.ArrowException, OSError) as err:
            raise DatasetError(f"LeRobot file {file} cannot be read: {str(err).splitlines()[0]} "
                               f"(truncated or not parquet)") from None
    for file, table in zip(files, tables):
        missing = [name for name in _REQUIRED if name not in table.column_names]
        if missing:
            raise DatasetError(f"LeRobot file {file} has no {', '.join(map(repr, missing))} column "
                               f"(the columns it needs: {', '.join(_REQUIRED)})")
    read = {}
    for feature in {*FEATURES.values(), "episode_index", "frame_index", "next.done"}:
        if all(feature in t.column_names for t in tables):
            read[feature] = np.concatenate([_column(t, feature, f) for f, t in zip(files, tables)])
    columns = {name: read[feature] for name, feature in FEATURES.items() if feature in read}
    for name in _VECTORS:  # a feature of shape [1] is a scalar column
        if name in columns:
            columns[name] = columns[name].reshape(len(columns[name]), -1)
    episode = read["episode_index"].astype(np.int64)
    columns.setdefault("episode", episode)
    if "next_observation" not in columns:
        obs = columns["observation"]
        last = np.append(episode[1:] != episode[:-1], True)
        columns["next_observation"] = np.where(last[:, None], obs, np.roll(obs, -1, axis=0))
    if "terminated" not in columns:
        columns["terminated"] = np.zeros(len(episode), dtype=bool)
    if "truncated" not in columns:
        columns["truncated"] = np.append(episode[1:] != episode[:-1], True) & ~columns["terminated"]
    if "reward" not in columns:
        columns["reward"] = np.zeros(len(episode), dtype=np.float32)
    own = info.get("torchrl_il") if isinstance(info.get("torchrl_il"), dict) else {}
    features = info.get("features") if isinstance(info.get("features"), dict) else {}
    specs = {"observation_shape": list(columns["observation"].shape[1:]),
             "action_shape": list(columns["action"].shape[1:])}
    if not isinstance(features.get("action"), dict):
        raise DatasetError(f"LeRobot info {path / INFO_FILE} has no 'action' feature")
    metadata = {**own, "task": own.get("task") or _single_task(path), "expert": own.get("expert"),
                "specs": own.get("specs") if isinstance(own.get("specs"), dict) else specs}
    return columns, metadata
