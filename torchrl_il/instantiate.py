"""The one place where config nodes become objects: ``_target_`` checked, then called.

A ``_target_`` can name only a public callable defined inside the ``torchrl_il``
package: the dotted name is checked before anything is imported, and resolved one
attribute at a time, so that neither ``os.system`` nor a name re-exported into one
of the package's modules (``torchrl_il.io.os.system``) is ever reached. Configs read
back from a run folder go through the same check.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
from types import ModuleType
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = ["ConfigError", "find_targets", "instantiate", "resolve_target"]

PACKAGE = "torchrl_il"


class ConfigError(ValueError):
    """A config value is out of range or names something that does not exist."""


def _refuse(target: Any, why: str) -> ConfigError:
    return ConfigError(f"_target_ {target!r} is refused: {why}; only public callables defined in the "
                       f"{PACKAGE} package can be built")


def _defined_in_package(obj: Any) -> bool:
    if isinstance(obj, ModuleType):
        name = obj.__name__
    else:
        name = getattr(obj, "__module__", None)
    return isinstance(name, str) and (name == PACKAGE or name.startswith(PACKAGE + "."))


def resolve_target(target: Any) -> Any:
    """The callable a ``_target_`` names, if it is a public one defined in ``torchrl_il``.

    The name is checked before anything is imported (``torchrl_il.`` first, no part
    starting with an underscore), then resolved one attribute at a time from the
    package: every step must be a module of the package or an object whose
    ``__module__`` is one, so a name re-exported from elsewhere is refused.

    Args:
        target: the dotted name, as a ``_target_`` holds it.

    Returns:
        The callable.

    Raises:
        ConfigError: anything else, in one line naming the target.

    Example:
        >>> resolve_target("torchrl_il.policies.make_gaussian_policy").__name__
        'make_gaussian_policy'
    """
    if not isinstance(target, str) or not target:
        raise _refuse(target, "it is not a dotted name")
    parts = target.split(".")
    if parts[0] != PACKAGE:
        raise _refuse(target, f"it is outside the {PACKAGE} package")
    if len(parts) < 2:
        raise _refuse(target, "it is not a callable")
    bad = [p for p in parts if not p.isidentifier() or p.startswith("_")]
    if bad:
        raise _refuse(target, f"{bad[0]!r} is not a public name")
    obj: Any = importlib.import_module(PACKAGE)
    for i, part in enumerate(parts[1:], start=2):
        prefix = ".".join(parts[:i])
        if isinstance(obj, ModuleType) and not hasattr(obj, part) and hasattr(obj, "__path__"):
            # A submodule of a package of ours that nothing has imported yet.
            if importlib.util.find_spec(prefix) is not None:
                importlib.import_module(prefix)
        child = obj.__dict__.get(part) if isinstance(obj, ModuleType) else getattr(obj, part, None)
        if child is None:
            raise _refuse(target, f"{prefix} does not exist")
        if not _defined_in_package(child):
            raise _refuse(target, f"{prefix} is not defined in {PACKAGE}")
        obj = child
    if isinstance(obj, ModuleType) or not callable(obj):
        raise _refuse(target, "it is not a callable")
    return obj


def find_targets(node: Any, path: str = "") -> list[str]:
    """The dotted keys of every ``_target_`` anywhere inside a config node, sorted."""
    if isinstance(node, (DictConfig, ListConfig)):
        node = OmegaConf.to_container(node, resolve=False)
    found = []
    if isinstance(node, dict):
        for key, value in node.items():
            where = f"{path}.{key}" if path else str(key)
            if key == "_target_":
                found.append(where)
            found += find_targets(value, where)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found += find_targets(value, f"{path}[{i}]")
    return sorted(found)


def instantiate(node: DictConfig, /, **kwargs: Any) -> Any:
    """Builds the object a node's ``_target_`` names, with ``kwargs`` added.

    Fields that describe the node rather than the object (``name``) are dropped.
    ``kwargs`` are passed as they are (specs and modules are no config values).
    The target must be a public callable defined in ``torchrl_il``
    (:func:`resolve_target`), and no option may hold a ``_target_`` of its own.

    Raises:
        ConfigError: in one line naming the target, for a refused target, a nested
            ``_target_``, or options the target does not take.
    """
    options = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)
    options.pop("name", None)
    target_name = options.pop("_target_", None)
    nested = find_targets(options)
    if nested:
        raise _refuse(target_name, f"its options hold a _target_ of their own ({nested[0]})")
    target = resolve_target(target_name)
    try:
        inspect.signature(target).bind(**options, **kwargs)
    except TypeError as err:
        raise ConfigError(f"_target_ {target_name!r} cannot take these options: {err}") from None
    except ValueError:  # no signature to check against (a builtin): let the call tell
        pass
    return target(**options, **kwargs)
