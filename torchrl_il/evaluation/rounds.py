"""Summaries of interactive runs: return against expert labels, and labels to a target.

Every interactive run's ``results.json`` holds ``"rounds"``, one record per round
with the cumulative expert labels and that round's evaluation. Across seeds the
rounds are matched by index (rounds of one algorithm collect the same number of
labels, except expert-gated DAgger, whose x-value is then the seeds' mean).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from torchrl_il.evaluation.aggregate import Cell, confidence_interval

__all__ = [
    "LabelsToTarget",
    "budget_table",
    "curves",
    "labels_to_reach",
    "labels_to_target_table",
    "plot_curves",
]


def _by_group(results: list[dict], rows: tuple[str, ...]) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in results:
        if "rounds" in r:
            groups[tuple(_get(r, k) for k in rows)].append(r)
    return dict(sorted(groups.items()))


def _get(result: dict, dotted: str):
    value = result
    for part in dotted.split("."):
        value = value[part]
    return value


def curves(
    results: list[dict], *, rows: tuple[str, ...] = ("task", "algo"), metric: str = "eval.normalized_return"
) -> dict[tuple, list[tuple[float, Cell]]]:
    """Per group, per round: (mean cumulative expert labels, mean and 95% CI of ``metric``)."""
    out = {}
    for group, runs in _by_group(results, rows).items():
        n_rounds = min(len(r["rounds"]) for r in runs)
        points = []
        for i in range(n_rounds):
            labels = [r["rounds"][i]["data"]["expert_labels"] for r in runs]
            values = [float(_get(r["rounds"][i], metric)) for r in runs]
            points.append((sum(labels) / len(labels), Cell(*confidence_interval(values), seeds=len(values))))
        out[group] = points
    return out


def _value_at_budget(run: dict, budget: int, metric: str, slack: float) -> float | None:
    """``metric`` of the last round with ``budget / slack .. budget * slack`` cumulative labels."""
    value = None
    for record in run["rounds"]:
        if budget / slack <= record["data"]["expert_labels"] <= budget * slack:
            value = float(_get(record, metric))
    return value


def budget_table(
    results: list[dict],
    budgets: tuple[int, ...] = (1000, 3000, 10000),
    *,
    rows: tuple[str, ...] = ("task", "algo"),
    metric: str = "eval.normalized_return",
    slack: float = 1.2,
) -> str:
    """Markdown: ``metric`` (mean ± 95% CI over seeds) at each label budget.

    A run's value at budget ``B`` is that of its last round with between
    ``B / slack`` and ``slack * B`` cumulative labels (a gated round can overshoot
    its share); a run with no such round has no value there.
    """
    header = [*rows, *[f"{b // 1000}k labels" if b % 1000 == 0 else f"{b} labels" for b in budgets], "seeds"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for group, runs in _by_group(results, rows).items():
        cells = []
        for b in budgets:
            values = [v for v in (_value_at_budget(r, b, metric, slack) for r in runs) if v is not None]
            if not values:
                cells.append("")
                continue
            mean, half = confidence_interval(values)
            cell = f"{mean:.3f}" if math.isnan(half) else f"{mean:.3f} ± {half:.3f}"
            # Fewer seeds than the group's where some run has no round near the budget.
            cells.append(cell if len(values) == len(runs) else f"{cell} (n={len(values)})")
        lines.append("| " + " | ".join([*map(str, group), *cells, str(len(runs))]) + " |")
    return "\n".join(lines) + "\n"


def labels_to_reach(run: dict, target: float, metric: str = "eval.normalized_return") -> float:
    """Cumulative expert labels at the first round reaching ``target``; ``inf`` if none did."""
    for record in run["rounds"]:
        if float(_get(record, metric)) >= target:
            return float(record["data"]["expert_labels"])
    return math.inf


@dataclass
class LabelsToTarget:
    """Labels to reach the target over the seeds of one group.

    Attributes:
        per_seed: each seed's labels (``inf`` where the target was never reached).
        reached: how many seeds reached it.
        mean, half_width: mean and 95% CI over the seeds that reached it.
        max_labels: the largest budget any seed of the group ran to.
    """

    per_seed: list[float]
    reached: int
    mean: float
    half_width: float
    max_labels: float

    def __str__(self) -> str:
        n = len(self.per_seed)
        if self.reached == 0:
            return f"not reached (> {self.max_labels:.0f})"
        ci = "" if math.isnan(self.half_width) else f" ± {self.half_width:.0f}"
        text = f"{self.mean:.0f}{ci}"
        return text if self.reached == n else f"{text} ({self.reached}/{n} seeds; others > {self.max_labels:.0f})"


def labels_to_target(runs: list[dict], target: float, metric: str = "eval.normalized_return") -> LabelsToTarget:
    per_seed = [labels_to_reach(r, target, metric) for r in runs]
    hit = [x for x in per_seed if math.isfinite(x)]
    mean, half = confidence_interval(hit) if hit else (math.inf, math.nan)
    max_labels = max(r["rounds"][-1]["data"]["expert_labels"] for r in runs)
    return LabelsToTarget(per_seed, len(hit), mean, half, max_labels)


def labels_to_target_table(
    results: list[dict], target: float = 0.95, *, rows: tuple[str, ...] = ("task", "algo"),
    metric: str = "eval.normalized_return",
) -> tuple[str, dict[tuple, LabelsToTarget]]:
    """Markdown of :func:`labels_to_target` per group, and the values behind it."""
    values = {g: labels_to_target(runs, target, metric) for g, runs in _by_group(results, rows).items()}
    header = [*rows, f"labels to reach {target}", "per seed"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for group, v in values.items():
        seeds = ", ".join("-" if math.isinf(x) else f"{x:.0f}" for x in v.per_seed)
        lines.append("| " + " | ".join([*map(str, group), str(v), seeds]) + " |")
    return "\n".join(lines) + "\n", values


def plot_curves(
    curve_data: dict[tuple, list[tuple[float, Cell]]], path: str | Path, *, ylabel: str = "normalized return",
    target: float | None = 0.95,
) -> Path:
    """One panel per task (the first row field), one line per algorithm, 95% CI bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({g[0] for g in curve_data})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), squeeze=False, sharey=True)
    for ax, task in zip(axes[0], tasks):
        for group, points in curve_data.items():
            if group[0] != task:
                continue
            xs = [p[0] for p in points]
            ys = [p[1].mean for p in points]
            hw = [0.0 if math.isnan(p[1].half_width) else p[1].half_width for p in points]
            line, = ax.plot(xs, ys, marker="o", ms=3, label=" / ".join(map(str, group[1:])))
            ax.fill_between(xs, [y - h for y, h in zip(ys, hw)], [y + h for y, h in zip(ys, hw)],
                            color=line.get_color(), alpha=0.15)
        if target is not None:
            ax.axhline(target, color="gray", lw=0.8, ls="--")
        ax.axhline(0.0, color="gray", lw=0.8, ls=":")
        ax.set_title(task)
        ax.set_xlabel("expert labels")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
