"""Turning a multirun's ``results.json`` files into a table, a plot and a results page."""

from __future__ import annotations

import json
import math
import os
import shlex
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from torchrl_il.sweeps import read_sweep

__all__ = [
    "Cell",
    "Aggregate",
    "confidence_interval",
    "iqm_over_tasks",
    "load_results",
    "plot_summary",
    "summarize",
    "summary_page",
    "to_markdown",
    "write_summary",
]

# Two-sided 95% Student-t quantiles by degrees of freedom (1..30); normal beyond.
_T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
        2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def confidence_interval(values: list[float]) -> tuple[float, float]:
    """Mean and half-width of the 95% Student-t confidence interval of the mean."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, math.nan
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    t = _T95[n - 2] if n - 1 <= len(_T95) else 1.96
    return mean, t * math.sqrt(var / n)


@dataclass(frozen=True)
class Aggregate:
    """A cross-task aggregate: the interquartile mean and its 95% stratified-bootstrap interval."""

    iqm: float
    low: float
    high: float
    runs: int
    tasks: int

    def __str__(self) -> str:
        return f"{self.iqm:.3f} [{self.low:.3f}, {self.high:.3f}]"


#: Bootstrap resamples of :func:`iqm_over_tasks`, and the seed of their generator.
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0


def iqm_over_tasks(scores: dict[str, dict[str, list[float]]], *, reps: int = BOOTSTRAP_REPS,
                   seed: int = BOOTSTRAP_SEED) -> dict[str, Aggregate]:
    """Per method, the interquartile mean of its normalized scores over tasks and runs, with
    ``rliable``'s stratified-bootstrap 95% interval (Agarwal et al., 2021: runs resampled
    within each task).

    Args:
        scores: method -> task -> one score per run. Every method needs the same tasks; a
            task's runs are cut to the fewest any method and task of the call has, so that
            the score matrix is rectangular.
        reps: bootstrap resamples.
        seed: the seed of the resampling, so that a report is reproducible.

    Raises:
        ValueError: a method without runs on some task of another method.

    Example:
        >>> agg = iqm_over_tasks({"bc": {"a": [0.1, 0.2, 0.9], "b": [0.5, 0.6, 0.7]}}, reps=200)
        >>> round(agg["bc"].iqm, 3), agg["bc"].runs, agg["bc"].tasks
        (0.5, 3, 2)
    """
    import numpy as np
    from rliable import library, metrics  # heavy (pandas, arch): imported for a report only

    tasks = sorted({t for per_task in scores.values() for t in per_task})
    for method, per_task in scores.items():
        missing = [t for t in tasks if not per_task.get(t)]
        if missing:
            raise ValueError(f"{method} has no runs on {', '.join(missing)}; every method needs every task")
    runs = min(len(v) for per_task in scores.values() for v in per_task.values())
    matrices = {m: np.array([[per_task[t][r] for t in tasks] for r in range(runs)], dtype=float)
                for m, per_task in scores.items()}
    # rliable draws its resampled runs from NumPy's global generator (its ``random_state`` only
    # reaches arch, which its own resampling bypasses): seed that, and put it back afterwards.
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        point, interval = library.get_interval_estimates(
            matrices, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps)
    finally:
        np.random.set_state(state)
    return {m: Aggregate(float(point[m][0]), float(interval[m][0][0]), float(interval[m][1][0]), runs, len(tasks))
            for m in scores}


def load_results(multirun_dir: str | Path, *, on_missing: Callable[[str], None] | None = None) -> list[dict]:
    """Reads every ``results.json`` below a directory (one per completed run).

    A partial sweep reads too: the jobs without results are left out
    (:func:`torchrl_il.sweeps.read_sweep` names them).

    Args:
        multirun_dir: the directory.
        on_missing: called with the line naming the jobs without results, if any.

    Raises:
        FileNotFoundError: the directory does not exist, or no run below it completed.
    """
    contents = read_sweep(multirun_dir)
    if contents.missing and on_missing is not None:
        on_missing(contents.missing_line())
    return contents.results


@dataclass
class Cell:
    """One group of runs that differ only in their seed."""

    mean: float
    half_width: float
    seeds: int


def _get(result: dict, dotted: str):
    value = result
    for part in dotted.split("."):
        value = value[part]
    return value


def summarize(
    results: list[dict],
    *,
    rows: tuple[str, ...] = ("task", "algo", "policy"),
    column: str = "data.demo_episodes",
    metric: str = "eval.normalized_return",
) -> dict[tuple, dict[object, Cell]]:
    """Groups runs by ``rows`` and ``column``; mean and 95% CI of ``metric`` over seeds."""
    groups: dict[tuple, dict[object, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in results:
        groups[tuple(_get(r, k) for k in rows)][_get(r, column)].append(float(_get(r, metric)))
    return {
        row: {col: Cell(*confidence_interval(v), seeds=len(v)) for col, v in sorted(cols.items())}
        for row, cols in sorted(groups.items())
    }


def to_markdown(
    summary: dict[tuple, dict[object, Cell]],
    *,
    rows: tuple[str, ...] = ("task", "algo", "policy"),
    column: str = "data.demo_episodes",
) -> str:
    """A markdown table: one row per group, ``mean ± CI`` per column value."""
    columns = sorted({c for cols in summary.values() for c in cols})
    header = [*rows, *[f"{column.split('.')[-1]}={c}" for c in columns]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row, cols in summary.items():
        cells = []
        for c in columns:
            cell = cols.get(c)
            if cell is None:
                cells.append("")
            elif math.isnan(cell.half_width):
                cells.append(f"{cell.mean:.3f} (n={cell.seeds})")
            else:
                cells.append(f"{cell.mean:.3f} ± {cell.half_width:.3f}")
        lines.append("| " + " | ".join([*map(str, row), *cells]) + " |")
    return "\n".join(lines) + "\n"


def plot_summary(
    summary: dict[tuple, dict[object, Cell]],
    path: str | Path,
    *,
    xlabel: str = "expert demonstrations",
    ylabel: str = "normalized return",
) -> Path:
    """One line per group with 95% CI error bars; log-scaled x when it spans a decade."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    xs_all = []
    for row, cols in summary.items():
        xs = list(cols)
        xs_all += xs
        ys = [cols[x].mean for x in xs]
        err = [0.0 if math.isnan(cols[x].half_width) else cols[x].half_width for x in xs]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=" / ".join(map(str, row)))
    if xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) >= 10:
        ax.set_xscale("log")
        ax.set_xticks(sorted(set(xs_all)), [str(x) for x in sorted(set(xs_all))])
    ax.axhline(1.0, color="gray", lw=0.8, ls="--")
    ax.axhline(0.0, color="gray", lw=0.8, ls=":")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_summary(
    summary: dict[tuple, dict[object, Cell]],
    out: str | Path,
    *,
    column: str = "data.demo_episodes",
    metric: str = "eval.normalized_return",
    png: str | Path | None = None,
) -> tuple[str, Path]:
    """Writes ``summary.md``, ``summary.json`` and the plot (``png``, or ``summary.png``) into ``out``.

    Returns:
        The markdown table and the plot's path.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = to_markdown(summary, column=column)
    (out / "summary.md").write_text(table)
    (out / "summary.json").write_text(json.dumps(
        [{"group": list(row), **{str(c): vars(cell) for c, cell in cols.items()}}
         for row, cols in summary.items()], indent=1))
    path = plot_summary(summary, png if png is not None else out / "summary.png",
                        ylabel=metric.split(".")[-1].replace("_", " "))
    return table, path


def summary_page(
    summary: dict[tuple, dict[object, Cell]],
    table: str,
    png: str | Path,
    *,
    doc: Path,
    multirun_dir: str | Path,
    n_runs: int,
    title: str,
    command: str | None = None,
    section: str | None = None,
    note: str | None = None,
    metric: str = "eval.normalized_return",
    column: str = "data.demo_episodes",
    bar: float = 0.8,
    level: str = "#",
) -> str:
    """A results page of a summary: the command that produced the runs, the table, the plot,
    and per column the groups whose mean reaches ``bar``.

    Args:
        summary: :func:`summarize` of the runs.
        table: its :func:`to_markdown`.
        png: the plot, linked relative to ``doc``'s folder.
        doc: the page (named in the command line that writes it).
        multirun_dir: the runs' folder, as the command line names it.
        n_runs: how many runs.
        title: the heading, at ``level`` (``"#"``; ``"##"`` for a section of a page).
        command: the multirun command; without it, no command lines.
        section, note: the page's section and a sentence on the runs' settings, as on the command line.
        metric, column: what the cells hold, and what the columns vary.
        bar: the level counted per column.

    Returns:
        The page's markdown.
    """
    lines = [f"{level} {title}", ""]
    if command:
        lines += ["Produced by:", "", "```bash", command,
                  f"python scripts/aggregate.py {multirun_dir} --doc {doc}"
                  + (f" --section {section}" if section else "")
                  + (f" --note {shlex.quote(note)}" if note else ""), "```", ""]
    lines += [f"{n_runs} runs; each cell is the mean ± the half-width of the 95% Student-t "
              f"confidence interval over seeds of `{metric}`." + (f" {note}" if note else ""),
              "", table, ""]
    columns = sorted({c for cols in summary.values() for c in cols})
    for c in columns:
        cells = [(row, cols[c]) for row, cols in summary.items() if c in cols]
        reached = [row[0] for row, cell in cells if cell.mean >= bar]
        lines.append(f"- {column.split('.')[-1]}={c}: {len(reached)} of {len(cells)} groups reach a "
                     f"mean of at least {bar}" + (f" ({', '.join(reached)})" if reached else ""))
    lines += ["", f"![{title}]({os.path.relpath(png, Path(doc).parent)})", ""]
    return "\n".join(lines)
