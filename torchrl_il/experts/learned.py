"""Learned experts: a SAC actor exported as a plain state dict, used as any other expert.

An exported expert is two files side by side: ``<name>.pt``, the state dict of the
actor's MLP (plain tensors, read as weights only by :func:`torchrl_il.io.load_torch_file`), and
``<name>.json``, its metadata: the task, the observation and action specs, the network
sizes, how it was trained (steps, wall time) and how it scored (its evaluated return,
and the returns of short episodes on fixed seeds, which a test replays). The experts
shipped with the library live in ``torchrl_il/experts/weights/``.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import torch
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP

from torchrl_il.envs.registry import action_bounds
from torchrl_il.experts.base import Expert
from torchrl_il.io import CheckpointError, atomic_torch_save, atomic_write_json, load_torch_file

__all__ = [
    "ExpertFileError",
    "LearnedExpert",
    "actor_mlp",
    "learned_expert_path",
    "load_learned_metadata",
    "save_learned_expert",
    "save_learned_metadata",
    "shipped_experts",
]

FORMAT_VERSION = 1

#: What a valid expert file is, for the messages that refuse one.
EXPERT_FORMAT = (
    "an exported expert is <name>.pt (the actor MLP's state dict, plain tensors) with <name>.json beside "
    "it (format_version, task, obs_dim, action_low, action_high, num_cells), as scripts/train_expert.py "
    "writes them"
)

# metadata field -> (what it must be, check)
_FIELDS = {
    "task": ("a task name", lambda v: isinstance(v, str) and bool(v)),
    "obs_dim": ("a positive integer", lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0),
    "action_low": ("a list of numbers", lambda v: _numbers(v)),
    "action_high": ("a list of numbers", lambda v: _numbers(v)),
    "num_cells": ("a list of positive integers",
                  lambda v: isinstance(v, list) and bool(v)
                  and all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in v)),
}


def _numbers(value) -> bool:
    return (isinstance(value, list) and bool(value)
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value))


class ExpertFileError(ValueError):
    """``expert.path`` names a file that is not an exported expert (or its metadata is incomplete)."""

    def __init__(self, path: str | Path, problem: str) -> None:
        super().__init__(f"expert.path {path}: {problem}; {EXPERT_FORMAT}")


def _weights_dir() -> Path:
    return Path(str(resources.files("torchrl_il.experts") / "weights"))


def shipped_experts() -> list[str]:
    """The tasks with an expert shipped in the package, sorted."""
    return sorted(p.stem for p in _weights_dir().glob("*.pt"))


def learned_expert_path(task: str) -> Path:
    """The ``.pt`` file of the expert shipped for ``task``; a one-line error if there is none."""
    path = _weights_dir() / f"{task}.pt"
    if not path.exists():
        raise ValueError(
            f"no learned expert is shipped for task {task!r}; tasks with one: "
            f"{', '.join(shipped_experts()) or 'none'} (or pass expert.path=<file.pt>)"
        )
    return path


def load_learned_metadata(path: str | Path) -> dict:
    """Reads and checks the metadata JSON beside an exported expert's ``.pt`` file.

    Raises:
        FileNotFoundError: there is no JSON beside the weights.
        ExpertFileError: the JSON is unreadable, is not an object, lacks a field, or
            holds a field of the wrong type or a format version this library cannot read.
    """
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not meta_path.is_file():
        raise FileNotFoundError(f"expert.path {path}: no metadata {meta_path.name} beside the expert weights; "
                                f"{EXPERT_FORMAT}")
    try:
        meta = json.loads(meta_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ExpertFileError(path, f"its metadata {meta_path.name} is not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise ExpertFileError(path, f"its metadata {meta_path.name} is not a JSON object")
    missing = [k for k in ("format_version", *_FIELDS) if k not in meta]
    if missing:
        raise ExpertFileError(path, f"its metadata {meta_path.name} lacks {', '.join(missing)}")
    if meta["format_version"] != FORMAT_VERSION:
        raise ExpertFileError(path, f"its metadata {meta_path.name} has format_version "
                                    f"{meta['format_version']!r}, this library reads {FORMAT_VERSION}")
    for key, (kind, check) in _FIELDS.items():
        if not check(meta[key]):
            raise ExpertFileError(path, f"{key} in {meta_path.name} must be {kind}, got {meta[key]!r}")
    if len(meta["action_low"]) != len(meta["action_high"]):
        raise ExpertFileError(path, f"action_low and action_high in {meta_path.name} differ in length")
    return meta


def _load_weights(path: Path) -> dict:
    try:
        state = load_torch_file(path, what="expert weights")
    except CheckpointError as err:
        raise ExpertFileError(path, str(err).removeprefix(f"expert weights {path} ")) from None
    if not isinstance(state, dict) or not state or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise ExpertFileError(path, "it is a torch file but not an actor's state dict of tensors "
                                    "(a training checkpoint is not an exported expert)")
    return state


def actor_mlp(obs_dim: int, action_dim: int, num_cells) -> MLP:
    """The SAC actor's MLP, observation to ``(loc, scale)``: what is trained and what is exported."""
    return MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=list(num_cells),
               activation_class=nn.ReLU)


def save_learned_expert(net: nn.Module, path: str | Path, metadata: dict) -> Path:
    """Exports a SAC actor's MLP (``(loc, scale)`` outputs) as ``path`` and ``path.json``.

    Args:
        net: the actor's MLP, as built by :func:`torchrl_il.trainers.make_sac_actor`.
        path: the ``.pt`` file to write.
        metadata: at least ``task``, ``obs_dim``, ``action_low``, ``action_high`` and
            ``num_cells``; written as JSON next to the weights.

    Returns:
        The path of the weights.
    """
    path = Path(path)
    _check_metadata(metadata)
    state = {k: v.detach().clone().contiguous() for k, v in net.state_dict().items()}
    atomic_torch_save(state, path)
    save_learned_metadata(path, metadata)
    return path


def _check_metadata(metadata: dict) -> None:
    required = ("task", "obs_dim", "action_low", "action_high", "num_cells")
    missing = [k for k in required if k not in metadata]
    if missing:
        raise ValueError(f"expert metadata lacks {', '.join(missing)}")


def save_learned_metadata(path: str | Path, metadata: dict) -> Path:
    """(Re)writes the metadata JSON beside an exported expert's ``.pt`` file."""
    _check_metadata(metadata)
    return atomic_write_json({"format_version": FORMAT_VERSION, **metadata}, Path(path).with_suffix(".json"))


class LearnedExpert(Expert):
    """A Markov expert acting with an exported SAC actor's deterministic action.

    The action is ``low + (tanh(loc) + 1) / 2 * (high - low)``, the squashed mean of the
    actor's ``TanhNormal``, batched over any leading dimensions.

    Args:
        action_spec: the task's action spec; it must match the exported one.
        path: the exported ``.pt`` file; ``None`` loads the expert shipped for ``task``.
        task: the task the expert is used on; the metadata must name the same task.

    Raises:
        ValueError: when the weights were exported for another task, or their
            observation or action specs differ from the task's.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> env = make_env("cheetah_run")
        >>> expert = LearnedExpert(env.action_spec, task="cheetah_run")
        >>> expert(env.reset())["expert_action"].shape
        torch.Size([6])
    """

    def __init__(
        self,
        action_spec: TensorSpec,
        *,
        task: str,
        path: str | Path | None = None,
        observation_dim: int | None = None,
        **kwargs,
    ) -> None:
        super().__init__(action_spec, **kwargs)
        path = Path(path) if path is not None else learned_expert_path(task)
        if not path.exists():
            raise FileNotFoundError(f"no expert weights at {path} (expert.path)")
        if not path.is_file():
            raise ExpertFileError(path, "it is not a file")
        if path.suffix != ".pt":
            raise ExpertFileError(path, "it is not a .pt file")
        meta = load_learned_metadata(path)
        if meta["task"] != task:
            raise ValueError(f"expert.path {path} was trained on task {meta['task']!r}, not {task!r}; "
                             f"pass an expert of {task!r} (tasks with a shipped one: "
                             f"{', '.join(shipped_experts()) or 'none'})")
        low = torch.as_tensor(meta["action_low"], dtype=torch.float32)
        high = torch.as_tensor(meta["action_high"], dtype=torch.float32)
        task_low, task_high = action_bounds(action_spec)
        act_dim = task_low.numel()
        if low.numel() != act_dim or not (torch.allclose(low, task_low) and torch.allclose(high, task_high)):
            raise ValueError(
                f"expert {path} has action bounds {meta['action_low']}..{meta['action_high']}, "
                f"the task's are {task_low.tolist()}..{task_high.tolist()}"
            )
        if observation_dim is not None and meta["obs_dim"] != observation_dim:
            raise ValueError(
                f"expert {path} reads {meta['obs_dim']}-dimensional observations, "
                f"task {task!r} has {observation_dim}"
            )
        self.metadata = meta
        self.path = path
        self.net = actor_mlp(meta["obs_dim"], act_dim, meta["num_cells"])
        state = _load_weights(path)
        try:
            self.net.load_state_dict(state)
        except RuntimeError as err:
            first = str(err).strip().splitlines()[0]
            raise ValueError(f"expert weights {path} do not match their metadata: {first}") from None
        self.net.requires_grad_(False)
        self.register_buffer("_mid", (high + low) / 2, persistent=False)
        self.register_buffer("_half", (high - low) / 2, persistent=False)

    def act(self, observation, state):
        if observation.shape[-1] != self.metadata["obs_dim"]:
            raise ValueError(
                f"expert {self.path} reads {self.metadata['obs_dim']}-dimensional observations, "
                f"got {observation.shape[-1]}"
            )
        with torch.no_grad():
            loc = self.net(observation.to(torch.float32))[..., : self._mid.numel()]
        return self._mid + self._half * torch.tanh(loc), {}

