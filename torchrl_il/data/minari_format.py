"""Minari datasets (HDF5 layout): written with Minari's own API, read as plain HDF5 arrays.

A Minari dataset is the folder ``<root>/<id>`` (``<id>`` is ``name-v<version>``,
``root`` is ``MINARI_DATASETS_PATH``, by default ``~/.minari/datasets``) holding
``data/main_data.hdf5`` and Minari's ``data/metadata.json``; TorchRL's
``MinariExperienceReplay(id, ..., load_from_local_minari=True)`` and
``minari.load_dataset(id)`` open it. Each episode is a group ``episode_<i>`` with
``observations`` (one row more than the steps: the last next observation),
``actions`` (the training target: the expert's label where there is one), ``rewards``,
``terminations`` and ``truncations``; the project's other per-step entries
(:mod:`~torchrl_il.data.steps`: ``episode``, ``executed_action``, ``round``, ``source``,
``expert_acted``) are ``infos``, one row per observation as Minari keeps them, row
``t`` holding step ``t``'s value (the last row repeats the last step's). The project's
metadata (task, expert, specs) sits under ``"torchrl_il"`` in Minari's metadata. A
dataset's reference scores (Minari's ``ref_min_score`` and ``ref_max_score``, the
returns of a random and of an expert policy, which D4RL's normalized score reads)
are read into the metadata as ``"reference_scores"`` (``{"min": ..., "max": ...}``), and
written back to Minari's keys when a dataset that has them is exported.

Reading opens the HDF5 file read-only and takes numeric datasets only: strings,
objects and variable-length values are refused (nothing read runs code).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from torchrl_il.data.steps import segment_starts
from torchrl_il.data.tensor_files import DatasetError, atomic_folder, read_json

__all__ = ["MINARI_FILE", "MINARI_METADATA", "is_minari_dataset", "minari_dataset_path", "read_minari",
           "reference_scores", "write_minari"]

MINARI_FILE = Path("data") / "main_data.hdf5"
MINARI_METADATA = Path("data") / "metadata.json"
#: Minari's environment variable naming its datasets' root.
DATASETS_ENV = "MINARI_DATASETS_PATH"
#: ``(namespace/)name-v<version>``, Minari's dataset ids.
DATASET_ID = re.compile(r"(?:[\w-]+/)?[\w.-]+-v\d+")
_INFOS = ("episode", "executed_action", "round", "source", "expert_acted", "next_observation")
_STEPS = {"actions": "action", "rewards": "reward", "terminations": "terminated", "truncations": "truncated"}


def is_minari_dataset(path: str | Path) -> bool:
    """Whether ``path`` is a Minari dataset folder (it holds ``data/main_data.hdf5``)."""
    return (Path(path) / MINARI_FILE).is_file()


def minari_dataset_path(dataset_id: str) -> Path:
    """The folder of the local Minari dataset ``dataset_id`` (under ``MINARI_DATASETS_PATH``).

    Raises:
        ValueError: ``dataset_id`` is not of Minari's form ``(namespace/)name-v<version>``.
    """
    if not DATASET_ID.fullmatch(dataset_id):
        raise ValueError(f"data.id={dataset_id!r} is not a Minari dataset id: (namespace/)name-v<version>, "
                         f"e.g. cartpole_balance-expert-v0")
    root = os.environ.get(DATASETS_ENV) or os.path.join(os.path.expanduser("~"), ".minari", "datasets")
    return Path(root) / dataset_id


def reference_scores(meta: dict) -> dict[str, float] | None:
    """``{"min": ref_min_score, "max": ref_max_score}`` of Minari metadata, ``None`` unless both are usable.

    Both must be finite numbers with ``max > min``, as a normalized score divides by their difference.

    Example:
        >>> reference_scores({"ref_min_score": -1200.0, "ref_max_score": -150.0})
        {'min': -1200.0, 'max': -150.0}
        >>> reference_scores({"ref_max_score": 10.0}) is None
        True
    """
    low, high = meta.get("ref_min_score"), meta.get("ref_max_score")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in (low, high)):
        return None
    if not high > low:
        return None
    return {"min": float(low), "max": float(high)}


@contextlib.contextmanager
def _datasets_root(root: Path) -> Iterator[None]:
    previous = os.environ.get(DATASETS_ENV)
    os.environ[DATASETS_ENV] = str(root)
    try:
        yield
    finally:
        if previous is None:
            del os.environ[DATASETS_ENV]
        else:
            os.environ[DATASETS_ENV] = previous


def write_minari(columns: dict[str, np.ndarray], out: str | Path, *, metadata: dict) -> Path:
    """Writes the columns of :func:`~torchrl_il.data.steps.step_columns` as the Minari dataset ``out``.

    Written into a temporary folder renamed into place. Each run of one episode id is
    a Minari episode (a corrective label, a single perturbed state, is an episode of
    one step); the next observations are the observations' following rows, or an
    ``infos`` entry where they are not (a corrective label's).

    Args:
        columns: the per-step columns.
        out: the dataset folder ``<root>/<name>-v<version>``.
        metadata: the project's metadata (task, expert, specs), kept under ``"torchrl_il"``;
            its ``"reference_scores"``, where it has them, become Minari's
            ``ref_min_score`` and ``ref_max_score``.

    Raises:
        ValueError: ``out``'s name is not a Minari dataset id.
        FileExistsError: ``out`` exists.
    """
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    out = Path(out)
    if not DATASET_ID.fullmatch(out.name):
        raise ValueError(f"--out {out}: a Minari dataset folder is named by its id, name-v<version> "
                         f"(e.g. {out.parent / 'cartpole_balance-expert-v0'})")
    specs = metadata.get("specs", {})
    obs, label = columns["observation"], columns["action"]
    low = np.asarray(specs.get("action_low", [-np.inf] * label.shape[1]), dtype=label.dtype)
    high = np.asarray(specs.get("action_high", [np.inf] * label.shape[1]), dtype=label.dtype)
    observation_space = gym.spaces.Box(-np.inf, np.inf, shape=obs.shape[1:], dtype=obs.dtype)
    action_space = gym.spaces.Box(low, high, shape=label.shape[1:], dtype=label.dtype)
    starts = segment_starts(columns["episode"])
    stops = np.append(starts[1:], len(obs))
    buffers = []
    for i, (start, stop) in enumerate(zip(starts.tolist(), stops.tolist())):
        steps = slice(start, stop)
        next_obs = columns["next_observation"][steps]
        infos = {name: np.concatenate([columns[name][steps], columns[name][stop - 1:stop]])
                 for name in _INFOS[:-1] if name in columns}
        if not np.array_equal(next_obs[:-1], obs[start + 1:stop]):
            infos["next_observation"] = np.concatenate([next_obs, next_obs[-1:]])
        buffers.append(EpisodeBuffer(
            id=i, observations=np.concatenate([obs[steps], next_obs[-1:]]), actions=label[steps],
            rewards=columns["reward"][steps], terminations=columns["terminated"][steps],
            truncations=columns["truncated"][steps], infos=infos))
    with atomic_folder(out) as tmp:
        stage = tmp / ".stage"
        with _datasets_root(stage.absolute()), warnings.catch_warnings():
            # Minari asks for an author, a code link and a Gymnasium env spec, which a
            # dm-control task has none of; the dataset's metadata names the task instead.
            warnings.filterwarnings("ignore", category=UserWarning, module=r"minari\.")
            minari.create_dataset_from_buffers(
                out.name, buffers, observation_space=observation_space, action_space=action_space,
                algorithm_name=str(metadata.get("algo", "expert demonstrations")),
                description=f"torchrl_il dataset: task {metadata.get('task')}, expert {metadata.get('expert')}",
                data_format="hdf5")
        for part in (stage / out.name).iterdir():
            os.replace(part, tmp / part.name)
        shutil.rmtree(stage)
        meta_file = tmp / MINARI_METADATA
        minari_meta = read_json(meta_file, what="Minari metadata")
        minari_meta["torchrl_il"] = metadata
        scores = metadata.get("reference_scores")
        if isinstance(scores, dict) and reference_scores(
                {"ref_min_score": scores.get("min"), "ref_max_score": scores.get("max")}) is not None:
            # Minari computes them only from a Gymnasium env spec, which a dm-control task has none of.
            minari_meta["ref_min_score"], minari_meta["ref_max_score"] = scores["min"], scores["max"]
        meta_file.write_text(json.dumps(minari_meta, indent=2))
    return out


def _space(meta: dict, name: str, where: Path) -> dict:
    space = meta.get(name)
    try:
        space = json.loads(space) if isinstance(space, str) else space
    except json.JSONDecodeError:
        space = None
    if not isinstance(space, dict) or space.get("type") != "Box" or not isinstance(space.get("shape"), list):
        raise DatasetError(f"{where}: {name} is not a Box space (the only kind this project reads)")
    return space


def _bounds(values) -> list[float] | None:
    if not isinstance(values, list) or not all(isinstance(v, (int, float)) for v in values):
        return None
    return [float(v) for v in values]


def _array(dataset, where: str) -> np.ndarray:
    import h5py

    if not isinstance(dataset, h5py.Dataset):
        raise DatasetError(f"{where} is a group, not an array")
    if dataset.dtype.kind not in "fiub" or h5py.check_vlen_dtype(dataset.dtype) is not None:
        raise DatasetError(f"{where} holds {dataset.dtype} values (refused: only plain numeric arrays are read)")
    return dataset[()]


def read_minari(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """The per-step columns and metadata of a Minari dataset folder (HDF5 layout).

    Returns:
        ``(columns, metadata)``: the columns of :mod:`~torchrl_il.data.steps`, and the
        project's metadata (``task``, ``expert``, ``specs``) from the dataset's own where
        it has it, else the specs from its spaces (``task`` unknown), with the
        dataset's ``"reference_scores"`` where it has them (:func:`reference_scores`).

    Raises:
        DatasetError: a missing or unreadable file (truncated, not HDF5), a missing
            entry, a non-numeric array, or episodes whose lengths disagree.
    """
    import h5py

    path = Path(path)
    meta = read_json(path / MINARI_METADATA, what="Minari metadata")
    file = path / MINARI_FILE
    parts: dict[str, list[np.ndarray]] = {}
    try:
        h5 = h5py.File(file, "r")
    except OSError as err:
        raise DatasetError(f"Minari file {file} cannot be read: {str(err).splitlines()[0]} "
                           f"(truncated or not HDF5)") from None
    with h5:
        names = [n for n in h5 if re.fullmatch(r"episode_\d+", n)]
        if not names:
            raise DatasetError(f"Minari file {file} holds no episode_<i> groups")
        for name in sorted(names, key=lambda n: int(n.split("_")[1])):
            group = h5[name]
            where = f"Minari file {file}: {name}"
            try:
                for entry in ("observations", *_STEPS):
                    if entry not in group:
                        raise DatasetError(f"{where} has no {entry!r} entry")
                obs = _array(group["observations"], f"{where}/observations")
                steps = {column: _array(group[entry], f"{where}/{entry}") for entry, column in _STEPS.items()}
                infos = group.get("infos")
                info = {key: _array(infos[key], f"{where}/infos/{key}") for key in _INFOS
                        if infos is not None and key in infos}
            except OSError as err:
                raise DatasetError(f"{where} cannot be read: {str(err).splitlines()[0]} (truncated?)") from None
            n = steps["action"].shape[0]
            if obs.shape[0] != n + 1 or any(v.shape[0] != n for v in steps.values()) \
                    or any(v.shape[0] != n + 1 for v in info.values()):
                raise DatasetError(f"{where}: {n} actions need {n + 1} observations and infos and {n} rewards, "
                                   f"terminations and truncations")
            episode = info.pop("episode", np.full(n + 1, int(name.split("_")[1]), dtype=np.int64))
            parts.setdefault("observation", []).append(obs[:-1])
            next_obs = info.pop("next_observation")[:-1] if "next_observation" in info else obs[1:]
            parts.setdefault("next_observation", []).append(next_obs)
            parts.setdefault("episode", []).append(episode[:-1])
            for column, value in {**steps, **{k: v[:-1] for k, v in info.items()}}.items():
                parts.setdefault(column, []).append(value)
    columns = {name: np.concatenate(values) for name, values in parts.items()}
    where = path / MINARI_METADATA
    own = meta.get("torchrl_il") if isinstance(meta.get("torchrl_il"), dict) else {}
    obs_space, act_space = _space(meta, "observation_space", where), _space(meta, "action_space", where)
    specs = {"observation_shape": obs_space["shape"][-1:], "action_shape": act_space["shape"][-1:]}
    low, high = _bounds(act_space.get("low")), _bounds(act_space.get("high"))
    if low is not None and high is not None:
        specs.update(action_low=low, action_high=high)
    metadata = {**own, "task": own.get("task"), "expert": own.get("expert"),
                "specs": own.get("specs") if isinstance(own.get("specs"), dict) else specs}
    metadata.pop("reference_scores", None)
    scores = reference_scores(meta)
    if scores is not None:
        metadata["reference_scores"] = scores
    return columns, metadata
