"""A dataset's transitions as named per-step columns: what the shared formats carry.

The exports (:mod:`~torchrl_il.data.minari_format`, :mod:`~torchrl_il.data.lerobot_format`)
write these columns and the imports read them back; :func:`transitions_from_columns`
rebuilds the TensorDict the project's loader checks. The training target is
``"action"``: the expert's label where the dataset has one (``"expert_action"``), the
executed action keeping its own column.

Columns, one row per transition (``N`` rows):

- ``observation``, ``next_observation``: float, ``[N, obs]``;
- ``action``: the training target, float ``[N, act]``; ``executed_action``: what was
  executed, where it differs from a label (datasets with ``"expert_action"``);
- ``reward`` (float), ``terminated``, ``truncated`` (bool): ``[N]``;
- ``episode``: the project's episode id, int64 ``[N]``;
- optional ``round``, ``source`` (int64) and ``expert_acted`` (bool).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_il import keys
from torchrl_il.data.tensor_files import DatasetError

__all__ = ["EXTRA_COLUMNS", "REQUIRED_COLUMNS", "segment_starts", "step_columns", "transitions_from_columns"]

REQUIRED_COLUMNS = ("observation", "next_observation", "action", "reward", "terminated", "truncated", "episode")
#: The project's entries carried as extra per-step columns where a dataset has them.
EXTRA_COLUMNS = {"round": keys.ROUND, "source": keys.SOURCE, "expert_acted": keys.EXPERT_ACTED}
_FLOAT = ("observation", "next_observation", "action", "executed_action", "reward")
_BOOL = ("terminated", "truncated", "expert_acted")
_INT = ("episode", "round", "source")


def _numpy(data: TensorDictBase, key) -> np.ndarray:
    return data.get(key).detach().cpu().contiguous().numpy()


def step_columns(data: TensorDictBase) -> dict[str, np.ndarray]:
    """The columns of a flat TensorDict of transitions (see the module's docstring).

    An episode's last step that is neither terminated nor truncated (an episode cut by
    the collector, as interactive rounds cut theirs) is marked truncated: a time limit.
    """
    label = keys.EXPERT_ACTION if keys.EXPERT_ACTION in data.keys() else keys.ACTION
    columns = {
        "observation": _numpy(data, keys.OBSERVATION),
        "next_observation": _numpy(data, (keys.NEXT, keys.OBSERVATION)),
        "action": _numpy(data, label),
        "reward": _numpy(data, (keys.NEXT, keys.REWARD)).reshape(-1),
        "terminated": _numpy(data, (keys.NEXT, keys.TERMINATED)).reshape(-1).astype(bool),
        "truncated": _numpy(data, (keys.NEXT, keys.TRUNCATED)).reshape(-1).astype(bool),
        "episode": _numpy(data, keys.EPISODE).astype(np.int64).reshape(-1),
    }
    if label == keys.EXPERT_ACTION and keys.ACTION in data.keys():
        columns["executed_action"] = _numpy(data, keys.ACTION)
    for name, key in EXTRA_COLUMNS.items():
        if key in data.keys():
            columns[name] = _numpy(data, key).reshape(-1)
    ends = np.append(segment_starts(columns["episode"])[1:], len(columns["episode"])) - 1
    open_end = ends[~(columns["terminated"][ends] | columns["truncated"][ends])]
    columns["truncated"] = columns["truncated"].copy()
    columns["truncated"][open_end] = True
    return columns


def segment_starts(episode: np.ndarray) -> np.ndarray:
    """The first row of each run of equal episode ids (a corrective label is a run of its own).

    Example:
        >>> segment_starts(np.array([0, 0, 1, 1, 1, 0])).tolist()
        [0, 2, 5]
    """
    if not len(episode):
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])


def _checked(columns: dict, name: str, where: str, rows: int, width: int | None = None) -> np.ndarray:
    if name not in columns:
        raise DatasetError(f"{where} has no {name!r} entry (the entries it needs: {', '.join(REQUIRED_COLUMNS)})")
    value = np.asarray(columns[name])
    kind = "f" if name in _FLOAT else "b" if name in _BOOL else "iu"
    ok = value.dtype.kind in kind or (name in _BOOL and value.dtype.kind in "iu")
    if not ok:
        expected = {"f": "floating point", "b": "boolean", "iu": "integer"}[kind]
        raise DatasetError(f"{where}: entry {name!r} holds {value.dtype} values, not {expected} ones")
    if value.shape[0] != rows or (width is not None and (value.ndim != 2 or value.shape[1] != width)):
        shape = f"[{rows}, {width}]" if width is not None else f"[{rows}]"
        raise DatasetError(f"{where}: entry {name!r} has shape {list(value.shape)}, expected {shape}")
    return value


def transitions_from_columns(columns: dict[str, np.ndarray], *, where: str) -> TensorDict:
    """The flat TensorDict of transitions the columns describe, for the project's checked form.

    ``"expert_action"`` is the training target (``action``) and ``"action"`` the
    executed action (``executed_action``, the target where there is none). Episode ids
    are renumbered densely from 0, in their order.

    Raises:
        DatasetError: a column is missing, of the wrong kind (floats, booleans,
            integers) or of the wrong shape, in one line naming ``where``.
    """
    obs = _checked(columns, "observation", where, len(columns.get("observation", ())))
    if obs.ndim != 2:
        raise DatasetError(f"{where}: entry 'observation' has shape {list(obs.shape)}, expected [steps, size]")
    rows = obs.shape[0]
    label = _checked(columns, "action", where, rows)
    if label.ndim != 2:
        raise DatasetError(f"{where}: entry 'action' has shape {list(label.shape)}, expected [steps, size]")
    executed = _checked(columns, "executed_action", where, rows, label.shape[1]) \
        if "executed_action" in columns else label
    episode = _checked(columns, "episode", where, rows).astype(np.int64)
    _, dense = np.unique(episode, return_inverse=True)
    done = {name: _checked(columns, name, where, rows).astype(bool).reshape(rows, 1)
            for name in ("terminated", "truncated")}
    is_init = np.zeros((rows, 1), dtype=bool)
    is_init[segment_starts(episode)] = True
    data = TensorDict({
        keys.OBSERVATION: torch.from_numpy(obs.copy()),
        keys.ACTION: torch.from_numpy(np.array(executed)),
        keys.EXPERT_ACTION: torch.from_numpy(label.copy()),
        keys.EPISODE: torch.from_numpy(dense.reshape(-1).astype(np.int64)),
        keys.IS_INIT: torch.from_numpy(is_init),
        keys.NEXT: {
            keys.OBSERVATION: torch.from_numpy(_checked(columns, "next_observation", where, rows, obs.shape[1]).copy()),
            keys.REWARD: torch.from_numpy(_checked(columns, "reward", where, rows).reshape(rows, 1).copy()),
            keys.TERMINATED: torch.from_numpy(done["terminated"]),
            keys.TRUNCATED: torch.from_numpy(done["truncated"]),
            keys.DONE: torch.from_numpy(done["terminated"] | done["truncated"]),
        },
    }, batch_size=[rows])
    for name, key in EXTRA_COLUMNS.items():
        if name in columns:
            value = _checked(columns, name, where, rows).reshape(rows)
            data.set(key, torch.from_numpy(value.astype(bool if name in _BOOL else np.int64)))
    return data
