"""Packages whose public names load on first use (PEP 562).

A package's ``__init__`` that imports every submodule makes ``import pkg.light_module``
pay for the heaviest one: ``torchrl_il.trainers.settings`` would load TorchRL's SAC
pieces. :func:`lazy_exports` gives a package a module ``__getattr__`` that imports the
submodule holding a name when the name is first read::

    __getattr__, __dir__, __all__ = lazy_exports(__name__, {
        "bc": ("BCTrainer", "make_replay_buffer"),
        "settings": ("SACSettings",),
    })

``from torchrl_il.trainers import BCTrainer`` then imports ``torchrl_il.trainers.bc``
only, and a submodule (``torchrl_il.trainers.sac``) is an attribute like any other.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable, Mapping

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: Mapping[str, tuple[str, ...]]
                 ) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package``, from submodule name -> public names.

    Args:
        package: the package's ``__name__``.
        exports: each submodule (relative, as ``"bc"``; or absolute, as ``"torchrl_il.io"``)
            and the public names it defines.

    Raises:
        ValueError: when two submodules export one name.
    """
    where: dict[str, str] = {}
    for module, names in exports.items():
        target = module if "." in module else f"{package}.{module}"
        for name in names:
            if name in where:
                raise ValueError(f"{package}: {name!r} is exported by both {where[name]} and {target}")
            where[name] = target

    def __getattr__(name: str) -> object:
        namespace = vars(sys.modules[package])
        module = where.get(name)
        if module is not None:
            value = getattr(importlib.import_module(module), name)
        elif not name.startswith("_") and importlib.util.find_spec(f"{package}.{name}") is not None:
            value = importlib.import_module(f"{package}.{name}")  # a submodule not imported yet
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value  # later lookups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *where})

    return __getattr__, __dir__, sorted(where)
