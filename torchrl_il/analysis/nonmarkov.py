"""The non-Markovian study: memory, history windows, recurrence, and copycat behaviour.

Reads the ``results.json`` of multiruns and their Hydra configs, and groups the runs
by what they vary: the backbone (``mlp``, ``history`` with its length, ``lstm``,
``gru``), the expert (scripted, delayed, smoothed), what the learner sees (full
observations or velocities hidden, with or without the previous action), and the
mitigation (action dropout, DAgger). Every figure is a mean and the half-width of
its 95% Student-t confidence interval over seeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_il.evaluation.aggregate import confidence_interval
from torchrl_il.sweeps import read_sweep

__all__ = ["Run", "Group", "backbone_label", "copycat_rows", "group_runs", "load_runs", "significant_drop"]

#: Backbones in the order the tables list them.
_BACKBONE_ORDER = ("mlp", "history", "lstm", "gru")


@dataclass
class Run:
    """One completed run: where it is, what it measured, and how it was configured."""

    path: Path
    result: dict
    cfg: dict

    @property
    def backbone(self) -> dict:
        return self.result.get("backbone") or {"name": "mlp"}

    def get(self, dotted: str, default=None):
        value = self.result
        for part in dotted.split("."):
            if not isinstance(value, dict) or part not in value:
                return default
            value = value[part]
        return value


def load_runs(multirun_dir: str | Path) -> list[Run]:
    """Every completed run below a folder, with its config (``.hydra/config.yaml``).

    The jobs of a partial sweep that have no results are left out
    (:func:`torchrl_il.sweeps.read_sweep` names them).
    """
    runs = []
    for run_dir, result in read_sweep(multirun_dir).runs:
        cfg_file = run_dir / ".hydra" / "config.yaml"
        cfg = OmegaConf.to_container(OmegaConf.load(cfg_file), resolve=False) if cfg_file.exists() else {}
        runs.append(Run(run_dir, result, cfg))
    return runs


def backbone_label(backbone: dict) -> str:
    """``mlp``, ``history k=4``, ``lstm``, ``gru``."""
    name = backbone.get("name", "mlp")
    return f"history k={backbone.get('length', 1)}" if name == "history" else name


def _sort_key(label: str) -> tuple:
    name = label.split(" ")[0]
    k = int(label.split("=")[1]) if "k=" in label else 0
    return (_BACKBONE_ORDER.index(name) if name in _BACKBONE_ORDER else 99, k)


@dataclass
class Group:
    """The runs of one setting, which differ only in their seed."""

    key: tuple
    values: dict[str, list[float]]

    def stat(self, metric: str) -> tuple[float, float]:
        return confidence_interval(self.values[metric])

    @property
    def seeds(self) -> int:
        return len(next(iter(self.values.values())))


def group_runs(runs: list[Run], key, metrics: dict[str, str]) -> list[Group]:
    """Groups runs by ``key(run)``; collects each ``metrics`` entry (name -> dotted path)."""
    groups: dict[tuple, dict[str, list[float]]] = {}
    for run in runs:
        k = key(run)
        bucket = groups.setdefault(k, {name: [] for name in metrics})
        for name, dotted in metrics.items():
            value = run.get(dotted)
            bucket[name].append(float("nan") if value is None else float(value))
    return [Group(k, v) for k, v in sorted(groups.items(), key=lambda kv: tuple(
        _sort_key(p) if isinstance(p, str) and p.split(" ")[0] in _BACKBONE_ORDER else (99, str(p)) for p in kv[0]))]


def significant_drop(base: list[float], other: list[float]) -> bool:
    """Whether ``other``'s mean is below ``base``'s with non-overlapping 95% intervals."""
    (m0, h0), (m1, h1) = confidence_interval(base), confidence_interval(other)
    return m1 < m0 and m1 + h1 < m0 - h0


def _mitigation(run: Run) -> str:
    if run.result["algo"] == "dagger":
        algo = run.cfg.get("algo", {})
        labels = run.result.get("data", {}).get("expert_labels")
        budget = f", {labels / 1000:g}k labels" if labels else ""
        return f"dagger (mix per {algo.get('mix_mode', 'step')}{budget})"
    dropout = run.cfg.get("loss", {}).get("action_dropout", 0.0) or 0.0
    return f"action dropout {dropout:g}" if dropout else "none"


def copycat_rows(runs: list[Run]) -> list[dict]:
    """One row per task, observation and backbone: return without the nuisance, with it,
    and with it under each mitigation; whether the drop is significant and how much of
    the return each mitigation recovers."""
    table: dict[tuple, dict[str, list[float]]] = {}
    for run in runs:
        bb = run.backbone
        setting = (run.result["task"], bb.get("observation", "full"), backbone_label(bb))
        if not bb.get("previous_action"):
            column = "without"
        else:
            mitigation = _mitigation(run)
            column = "with" if mitigation == "none" else mitigation
        table.setdefault(setting, {}).setdefault(column, []).append(run.result["eval"]["normalized_return"])
    rows = []
    for setting in sorted(table, key=lambda s: (s[0], s[1], _sort_key(s[2]))):
        cols = table[setting]
        row = {"task": setting[0], "observation": setting[1], "backbone": setting[2], "columns": cols}
        base, nuisance = cols.get("without"), cols.get("with")
        row["drop"] = bool(base and nuisance and significant_drop(base, nuisance))
        base_mean = confidence_interval(base)[0] if base else None
        row["recovery"] = {
            name: confidence_interval(values)[0] / base_mean
            for name, values in cols.items() if name not in ("without", "with") and base_mean
        }
        rows.append(row)
    return rows
