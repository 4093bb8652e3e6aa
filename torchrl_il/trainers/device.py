"""Where a learner trains: ``train.device`` resolved to a torch device."""

from __future__ import annotations

import copy

import torch

__all__ = ["DEVICES", "on_host", "resolve_device"]

#: The choices of ``train.device``.
DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """The torch device ``train.device=name`` trains on.

    ``"auto"`` is the GPU where torch sees one, else the CPU; ``"cuda"`` needs a GPU.

    Raises:
        ValueError: an unknown name, or ``"cuda"`` where torch sees no GPU (one line each).

    Example:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    if name not in DEVICES:
        raise ValueError(f"unknown train.device {name!r}; valid choices: {', '.join(DEVICES)}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("train.device=cuda, but torch sees no CUDA GPU here; use train.device=auto or cpu")
    return torch.device(name)


def on_host(module: torch.nn.Module, copy_of: torch.nn.Module | None = None) -> torch.nn.Module:
    """``module`` as collection and evaluation run it, on the CPU: itself where it is there.

    Elsewhere its weights are copied into ``copy_of`` (a host copy made before, of the same
    architecture), as TorchRL's collectors sync a trained policy's weights into theirs, or
    into a new host copy.

    Example:
        >>> layer = torch.nn.Linear(2, 1)
        >>> on_host(layer) is layer
        True
    """
    first = next(iter((*module.parameters(), *module.buffers())), None)
    if first is None or first.device.type == "cpu":
        return module
    if copy_of is None:
        return copy.deepcopy(module).to("cpu")
    copy_of.load_state_dict(module.state_dict())
    return copy_of
