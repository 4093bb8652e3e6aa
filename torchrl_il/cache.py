"""The library's cache folder: reference evaluations and compiled graphs, safe to delete.

``TORCHRL_IL_CACHE`` names the folder; by default it is ``torchrl_il`` under
``XDG_CACHE_HOME`` (``~/.cache``). ``TORCHRL_IL_CACHE=off`` turns every cache off.
Whatever is in it can be recomputed: deleting the folder costs time, never results.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CACHE_ENV", "cache_dir"]

#: The environment variable that names the cache folder (``off`` disables caching).
CACHE_ENV = "TORCHRL_IL_CACHE"


def cache_dir(part: str) -> Path | None:
    """``<cache folder>/<part>``, or ``None`` when caching is off (not created here).

    Example:
        >>> import os
        >>> os.environ["TORCHRL_IL_CACHE"] = "/tmp/il-cache"
        >>> cache_dir("references").as_posix()
        '/tmp/il-cache/references'
        >>> os.environ["TORCHRL_IL_CACHE"] = "off"
        >>> cache_dir("references") is None
        True
        >>> del os.environ["TORCHRL_IL_CACHE"]
    """
    root = os.environ.get(CACHE_ENV)
    if root is not None and root.strip().lower() in ("off", "0", "false", "none", ""):
        return None
    if root is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "torchrl_il")
    return Path(root) / part
