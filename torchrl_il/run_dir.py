"""One run folder, read: its config, results, rounds, status and saved policies.

A finished run leaves a folder that the study scripts, the aggregate tables and the
sweep reader all read; :class:`RunDir` is the one reader of it, so each file's name
and format is known in one place. Reading is safe: JSON is parsed as JSON, the
config as YAML with a safe loader and nothing in it resolved or built, and the torch
files are only named here, to be read by :func:`torchrl_il.io.load_torch_file` (weights
only). A config that is built from (a policy) goes through
:func:`torchrl_il.config.read_run_config`, which refuses any ``_target_`` but a policy
factory.

Example:
    >>> import json, tempfile
    >>> from pathlib import Path
    >>> folder = Path(tempfile.mkdtemp())
    >>> _ = (folder / "results.json").write_text(json.dumps({"task": "t", "rounds": [{"round": 0}]}))
    >>> run = RunDir(folder)
    >>> run.finished, run.results["task"], run.rounds
    (True, 't', [{'round': 0}])
    >>> run.config is None  # no .hydra/config.yaml
    True
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

__all__ = [
    "CHECKPOINT_FILE",
    "CONFIG_FILE",
    "OVERRIDES_FILE",
    "RESULTS_FILE",
    "ROUND_POLICIES_DIR",
    "STATUS_FILE",
    "WANDB_RUN_FILE",
    "NoRunsSelectedError",
    "RunDir",
    "read_json_object",
]

RESULTS_FILE = "results.json"
STATUS_FILE = "status.json"
#: the composed config Hydra saves in every run folder, and the overrides it was composed with
CONFIG_FILE = ".hydra/config.yaml"
OVERRIDES_FILE = ".hydra/overrides.yaml"
#: a BC run's (or GAIL run's) final state: ``{"policy": state dict, ...}``
CHECKPOINT_FILE = "checkpoint.pt"
#: the id of the run's wandb run, ``{"id": ...}``: a run started again in the folder continues that wandb run
WANDB_RUN_FILE = "wandb_run.json"
#: an interactive run's policy after each round: ``round_000.pt``, ``round_001.pt``, ...
ROUND_POLICIES_DIR = "interactive/policies"


class NoRunsSelectedError(LookupError):
    """A folder holds finished runs, but none of those a study reads (another task, another study)."""


def read_json_object(path: Path) -> dict | None:
    """The JSON object a file holds; ``None`` when it is missing, unreadable, or not an object."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


class RunDir:
    """A run folder and what a run wrote into it.

    Args:
        path: the run folder.
        results: its ``results.json`` when the caller already read it (a sweep reader
            does); read on first use otherwise.
    """

    def __init__(self, path: str | Path, *, results: dict | None = None) -> None:
        self.path = Path(path)
        if results is not None:
            self.__dict__["results"] = results

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RunDir) and other.path == self.path

    def __hash__(self) -> int:
        return hash(self.path)

    @property
    def results_file(self) -> Path:
        return self.path / RESULTS_FILE

    @property
    def config_file(self) -> Path:
        return self.path / CONFIG_FILE

    @property
    def checkpoint_file(self) -> Path:
        """The run's final ``checkpoint.pt`` (it may not exist)."""
        return self.path / CHECKPOINT_FILE

    @cached_property
    def results(self) -> dict | None:
        """``results.json`` (written once the run finished); ``None`` when missing or unreadable."""
        return read_json_object(self.results_file)

    @property
    def finished(self) -> bool:
        """Whether the run wrote readable results."""
        return self.results is not None

    @property
    def rounds(self) -> list[dict]:
        """The round records of an interactive run's results (empty for other runs)."""
        return list((self.results or {}).get("rounds", []))

    @cached_property
    def config(self) -> dict | None:
        """The run's composed config (``.hydra/config.yaml``) as plain values, interpolations unresolved.

        ``None`` when the folder has none. Read with a safe YAML loader and nothing
        built from it; to build from it, read it with
        :func:`torchrl_il.config.read_run_config`.
        """
        if not self.config_file.is_file():
            return None
        return OmegaConf.to_container(OmegaConf.load(self.config_file), resolve=False)

    @cached_property
    def status(self) -> dict:
        """``status.json`` (``running``, ``finished``, ``skipped``, ``failed``); empty when absent."""
        return read_json_object(self.path / STATUS_FILE) or {}

    @property
    def wandb_run_id(self) -> str | None:
        """The id of the run's wandb run (``wandb_run.json``); ``None`` when it has none."""
        run_id = (read_json_object(self.path / WANDB_RUN_FILE) or {}).get("id")
        return run_id if isinstance(run_id, str) and run_id else None

    @cached_property
    def overrides(self) -> list[str] | None:
        """The job's overrides: from ``status.json``, else ``.hydra/overrides.yaml``; ``None`` if neither."""
        overrides = self.status.get("overrides")
        if overrides is None and (self.path / OVERRIDES_FILE).is_file():
            try:
                overrides = list(OmegaConf.load(self.path / OVERRIDES_FILE))
            except (OSError, ValueError):
                overrides = None
        return None if overrides is None else [str(o) for o in overrides]

    def round_policy_file(self, round_index: int) -> Path:
        """Where an interactive run saved the policy of round ``round_index``."""
        return self.path / ROUND_POLICIES_DIR / f"round_{round_index:03d}.pt"

    def round_policies(self) -> list[tuple[dict[str, Any], Path]]:
        """``(round record, policy file)`` for each round whose policy file exists, in round order."""
        out = []
        for record in self.rounds:
            path = self.round_policy_file(record["round"])
            if path.is_file():
                out.append((record, path))
        return out
