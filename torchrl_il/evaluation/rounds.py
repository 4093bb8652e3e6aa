"""Summaries of interactive runs: return against expert labels, and labels to a target.

Every interactive run's ``results.json`` holds ``"rounds"``, one record per round
with the cumulative expert labels and that round's evaluation. Across seeds the
rounds are matched by index (rounds of one algorithm collect the same number of
labels, except expert-gated DAgger, whose x-value is then the seeds' mean).
:func:`interactive_section` and :func:`imperfect_section` write the results page's
sections on them.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from torchrl_il.evaluation.aggregate import Cell, confidence_interval
from torchrl_il.sweeps import read_sweep

__all__ = [
    "DEFAULT_BUDGETS",
    "CONFIRM_FACTOR",
    "HoldPoint",
    "LabelsToTarget",
    "area_under_curve",
    "budget_table",
    "compute_line",
    "curves",
    "imperfect_section",
    "interactive_section",
    "labels_comparison",
    "labels_to_reach",
    "labels_to_target_table",
    "plot_curves",
    "read_results_with_config",
]

#: The expert-label budgets tabulated by default, as on the command line.
DEFAULT_BUDGETS = "1000,3000,10000"
INTERACTIVE_TITLE = "Interactive imitation: normalized return against expert labels"
IMPERFECT_TITLE = "Imperfect experts"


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


#: A run supports "held from L labels" only if it went on to at least this many times L.
CONFIRM_FACTOR = 2.0


@dataclass(frozen=True)
class HoldPoint:
    """Where one run reached a target and held it.

    Attributes:
        labels: cumulative expert labels at the first round from which every later
            round stays at or above the target; ``inf`` if the last round is below it.
        confirmed: the run went on to at least :data:`CONFIRM_FACTOR` times ``labels``,
            so the hold was seen over as long again; only confirmed holds are claimed.
    """

    labels: float
    confirmed: bool

    def __str__(self) -> str:
        if math.isinf(self.labels):
            return "-"
        return f"{self.labels:.0f}" if self.confirmed else f"({self.labels:.0f})"


def labels_to_reach(run: dict, target: float, metric: str = "eval.normalized_return",
                    confirm: float = CONFIRM_FACTOR) -> HoldPoint:
    """Reach and hold: the labels at the first round after which every round stays at or above ``target``.

    A first crossing is a noisy statistic (one evaluation that happens to pass); this
    one asks that the run stay there, and that it ran on to ``confirm`` times those
    labels for the claim to count (:attr:`HoldPoint.confirmed`).

    Example:
        >>> rounds = [{"eval": {"normalized_return": v}, "data": {"expert_labels": 1000 * (i + 1)}}
        ...           for i, v in enumerate([0.2, 0.96, 0.9, 0.97, 0.98, 0.99, 0.99, 0.99])]
        >>> labels_to_reach({"rounds": rounds}, 0.95)
        HoldPoint(labels=4000.0, confirmed=True)
    """
    held = math.inf
    for record in reversed(run["rounds"]):
        if float(_get(record, metric)) < target:
            break
        held = float(record["data"]["expert_labels"])
    last = float(run["rounds"][-1]["data"]["expert_labels"])
    return HoldPoint(held, math.isfinite(held) and last >= confirm * held)


def area_under_curve(run: dict, metric: str = "eval.normalized_return") -> float:
    """The mean of ``metric`` over the run's range of labels: the trapezoid area under
    return against cumulative labels, divided by that range (the value itself for one round)."""
    xs = [float(r["data"]["expert_labels"]) for r in run["rounds"]]
    ys = [float(_get(r, metric)) for r in run["rounds"]]
    if len(xs) == 1 or xs[-1] == xs[0]:
        return ys[-1]
    area = sum((x1 - x0) * (y0 + y1) / 2 for x0, x1, y0, y1 in zip(xs, xs[1:], ys, ys[1:]))
    return area / (xs[-1] - xs[0])


@dataclass
class LabelsToTarget:
    """Reach and hold over the seeds of one group, with the final return and the area beside it.

    Attributes:
        per_seed: each seed's :class:`HoldPoint`.
        reached: how many seeds reached and held the target, confirmed.
        mean, half_width: mean and 95% CI of the labels over those seeds.
        max_labels: the largest budget any seed of the group ran to.
        final, auc: mean and 95% CI over seeds of the final evaluation and of :func:`area_under_curve`.
        labels, queries: mean over seeds of the run's expert labels and expert queries.
    """

    per_seed: list[HoldPoint]
    reached: int
    mean: float
    half_width: float
    max_labels: float
    final: Cell | None = None
    auc: Cell | None = None
    labels: float = math.nan
    queries: float = math.nan

    def __str__(self) -> str:
        n = len(self.per_seed)
        if self.reached == 0:
            return f"not held (> {self.max_labels:.0f})"
        ci = "" if math.isnan(self.half_width) else f" ± {self.half_width:.0f}"
        text = f"{self.mean:.0f}{ci}"
        return text if self.reached == n else f"{text} ({self.reached}/{n} seeds)"


def labels_to_target(runs: list[dict], target: float, metric: str = "eval.normalized_return") -> LabelsToTarget:
    per_seed = [labels_to_reach(r, target, metric) for r in runs]
    hit = [p.labels for p in per_seed if p.confirmed]
    mean, half = confidence_interval(hit) if hit else (math.inf, math.nan)
    max_labels = max(r["rounds"][-1]["data"]["expert_labels"] for r in runs)
    final = [float(_get(r, metric)) for r in runs]
    auc = [area_under_curve(r, metric) for r in runs]
    labels = [float(r["data"]["expert_labels"]) for r in runs]
    queries = [float(r["data"].get("expert_queries", r["data"]["expert_labels"])) for r in runs]
    return LabelsToTarget(per_seed, len(hit), mean, half, max_labels,
                          final=Cell(*confidence_interval(final), seeds=len(final)),
                          auc=Cell(*confidence_interval(auc), seeds=len(auc)),
                          labels=sum(labels) / len(labels), queries=sum(queries) / len(queries))


def _cell(cell: Cell) -> str:
    return f"{cell.mean:.3f}" if math.isnan(cell.half_width) else f"{cell.mean:.3f} ± {cell.half_width:.3f}"


def labels_to_target_table(
    results: list[dict], target: float = 0.95, *, rows: tuple[str, ...] = ("task", "algo"),
    metric: str = "eval.normalized_return",
) -> tuple[str, dict[tuple, LabelsToTarget]]:
    """Markdown of :func:`labels_to_target` per group, and the values behind it."""
    values = {g: labels_to_target(runs, target, metric) for g, runs in _by_group(results, rows).items()}
    header = [*rows, f"labels to reach and hold {target}", "per seed", "final return", "area under curve",
              "expert labels", "expert queries"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for group, v in values.items():
        seeds = ", ".join(map(str, v.per_seed))
        lines.append("| " + " | ".join([*map(str, group), str(v), seeds, _cell(v.final), _cell(v.auc),
                                        f"{v.labels:.0f}", f"{v.queries:.0f}"]) + " |")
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


# -- the results page's sections -------------------------------------------------------


def read_results_with_config(root: str | Path, *, on_missing: Callable[[str], None] | None = None) -> list[dict]:
    """The finished runs' results below ``root``, each with its run's composed config.

    Each result gains ``"config"`` (the run's ``.hydra/config.yaml``, else the config
    its results recorded), ``"expert_kind"`` (the expert the run used, as its results
    recorded it) and ``"results_mtime"`` (when the run ended).

    Args:
        root: the folder (:func:`torchrl_il.sweeps.read_sweep`).
        on_missing: called with the line naming the jobs without results, if any.

    Raises:
        FileNotFoundError: ``root`` is not a folder, or no run below it finished.
    """
    contents = read_sweep(root)
    if contents.missing and on_missing is not None:
        on_missing(contents.missing_line())
    out = []
    for run in contents.run_dirs:
        res = run.results
        config = run.config
        # The kind the run used: the resolved config its results recorded (the composed
        # one may hold an interpolation, the task's own expert ``${env.expert}``).
        recorded = res.get("config", {}).get("expert", {}).get("kind")
        res["config"] = config if config is not None else res.get("config", {})
        res["expert_kind"] = recorded or res["config"].get("expert", {}).get("kind", "scripted")
        res["results_mtime"] = run.results_file.stat().st_mtime
        out.append(res)
    return out


def compute_line(results: list[dict]) -> str:
    """One sentence on the compute the runs used: run time summed, and wall-clock time from first start to last end."""
    total = sum(r["time"]["total_s"] for r in results)
    first_start = min(r["results_mtime"] - r["time"]["total_s"] for r in results)
    wall = max(r["results_mtime"] for r in results) - first_start
    return (f"Compute: {len(results)} runs, {total / 3600:.2f} CPU-thread-hours of run time in all "
            f"(sum of `time.total_s`, one thread per job), {wall / 60:.1f} minutes of wall-clock time "
            f"from the first run's start to the last run's end.")


def labels_comparison(values: dict[tuple, LabelsToTarget], baseline: str = "bc",
                      challenger: str = "dagger") -> list[str]:
    """Per task, whether ``challenger`` needs no more expert labels than ``baseline`` to reach the target."""
    lines = []
    tasks = sorted({g[0] for g in values})
    for task in tasks:
        b, c = values.get((task, baseline)), values.get((task, challenger))
        if b is None or c is None:
            continue
        b_need = b.mean if b.reached == len(b.per_seed) else math.inf
        c_need = c.mean if c.reached == len(c.per_seed) else math.inf
        if math.isinf(b_need) and math.isinf(c_need):
            verdict = "neither reaches the target on every seed within the budget"
        elif math.isinf(b_need):
            verdict = f"{challenger} reaches it with {c_need:.0f} labels, {baseline} does not on every seed"
        elif math.isinf(c_need):
            verdict = f"{baseline} reaches it with {b_need:.0f} labels, {challenger} does not on every seed"
        else:
            ratio = c_need / b_need
            verdict = (f"{challenger} needs {c_need:.0f}, {baseline} {b_need:.0f} labels "
                       f"({ratio:.2f} of {baseline}'s)")
        no_more = c_need <= b_need or (math.isinf(c_need) and math.isinf(b_need))
        lines.append(f"- {task}: {verdict}; {challenger} needs no more labels than {baseline}: "
                     f"{'yes' if no_more else 'no'}.")
    return lines


def interactive_section(multirun_dir: Path, *, title: str | None = None, target: float = 0.95,
                        budgets: str = DEFAULT_BUDGETS, expert: str | None = None, png: Path | None = None,
                        doc: Path | None = None, section: str | None = None, command: str | None = None,
                        on_missing: Callable[[str], None] | None = None) -> str:
    """The results page's section on runs in rounds: return at label budgets, and labels to a target.

    The normalized return at each budget of expert labels (:func:`budget_table`), the
    labels to reach and hold ``target`` (:func:`labels_to_target_table`),
    DAgger against BC (:func:`labels_comparison`), the compute used, and the plot of
    return against labels (:func:`plot_curves`, at ``png`` or ``multirun_dir/rounds.png``).

    Args:
        multirun_dir: the runs' folder (runs without rounds are left out).
        title: the section's heading.
        target: the normalized return to reach.
        budgets: the label budgets, comma-separated as on the command line.
        expert: only the runs of this expert kind.
        png: where the plot goes.
        doc, section, command: the page, its section and the multirun command, quoted in
            the section's command lines (no command lines without ``command``).
        on_missing: called with the line naming the jobs without results, if any.

    Returns:
        The markdown section.
    """
    title = title or INTERACTIVE_TITLE
    results = [r for r in read_results_with_config(multirun_dir, on_missing=on_missing) if "rounds" in r]
    if expert:
        results = [r for r in results if r["expert_kind"] == expert]
    budgets_md = budget_table(results, tuple(int(b) for b in budgets.split(",")))
    target_md, values = labels_to_target_table(results, target)
    plot = plot_curves(curves(results), png or (multirun_dir / "rounds.png"), target=target)
    lines = [f"## {title}", ""]
    if command:
        lines += ["Produced by:", "", "```bash", command,
                  f"python scripts/aggregate.py {multirun_dir} --interactive"
                  + (f" --doc {doc}" if doc else "")
                  + (f" --section {section}" if section else "")
                  + (f" --budgets {budgets}" if budgets != DEFAULT_BUDGETS else "")
                  + (f" --png {png}" if png else "")
                  + (f' --title "{title}"' if title else ""), "```", ""]
    lines += [compute_line(results), "",
              "Normalized return (mean ± half-width of the 95% Student-t confidence interval over seeds) "
              "at each budget B of expert labels: the last round with between B / 1.2 and 1.2 B labels. "
              "A blank cell: no round of the runs came near B (a gated run that was rarely taken over "
              "collects fewer labels than its share); `(n=k)`: only k seeds had such a round.", "",
              budgets_md, "",
              f"Reach and hold: the expert labels at the first round from which every later round's "
              f"evaluation stays at or above {target} normalized return (mean ± 95% CI over the seeds "
              f"that hold it; `-`: the run's last round is below it; in parentheses: held to the end of "
              f"a run that did not go on to {CONFIRM_FACTOR:g} times those labels, so not counted). "
              "Beside it, over all seeds: the final evaluation, the area under return against labels "
              "(the mean return over the run's range of labels), and the expert labels and queries "
              "(the expert gate queries the expert at every step, labelled or not).", "", target_md, ""]
    lines += labels_comparison(values)
    link = os.path.relpath(plot, doc.parent) if doc else plot
    lines += ["", f"![normalized return against expert labels]({link})", ""]
    return "\n".join(lines)


def imperfect_section(multirun_dir: Path, *, title: str | None = None, budgets: str = DEFAULT_BUDGETS,
                      baseline: Path | None = None, doc: Path | None = None, section: str | None = None,
                      command: str | None = None, on_missing: Callable[[str], None] | None = None) -> str:
    """The results page's section on imperfect experts: each expert's own return beside its learners'.

    Per task, expert kind and algorithm: the expert's return and the learner's at the
    last budget of ``budgets`` (mean ± 95% CI over seeds), and their ratio; with
    ``baseline``, the scripted-expert runs of that multirun join the table.
    Arguments as :func:`interactive_section`.

    Returns:
        The markdown section.
    """
    title = title or IMPERFECT_TITLE
    results = [r for r in read_results_with_config(multirun_dir, on_missing=on_missing) if "rounds" in r]
    budget = int(budgets.split(",")[-1])
    compute = compute_line(results)
    if baseline is not None:
        # The same algorithms with the scripted expert, from another multirun.
        keep = {(r["task"], r["algo"]) for r in results}
        results += [r for r in read_results_with_config(baseline, on_missing=on_missing)
                    if "rounds" in r and r["expert_kind"] == "scripted" and (r["task"], r["algo"]) in keep]
    scripted = {}
    for r in results:
        if r["expert_kind"] == "scripted":
            scripted.setdefault(r["task"], []).append(r["expert"]["return_mean"])
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["task"], r["expert_kind"], r["algo"]), []).append(r)
    header = ["task", "expert", "algo", "expert's own return", f"learner return at {budget // 1000}k labels",
              "learner / expert", "seeds"]
    lines = [f"## {title}", ""]
    if command:
        lines += ["Produced by:", "", "```bash", command,
                  f"python scripts/aggregate.py {multirun_dir} --imperfect"
                  + (f" --baseline {baseline}" if baseline else "")
                  + (f" --doc {doc}" if doc else "")
                  + (f" --section {section}" if section else ""), "```", ""]
    lines += [compute + (" The scripted-expert rows are runs of the baseline multirun." if baseline else ""), "",
              "Returns are raw episode returns over the evaluation seeds (mean ± 95% CI over run seeds); "
              "the expert's own return is the imperfect expert acting on the same seeds"
              + (", beside the scripted expert's: " + ", ".join(
                  f"{t} {sum(v) / len(v):.1f}" for t, v in sorted(scripted.items())) if scripted else "") + ".",
              "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (task, kind, algo), runs in sorted(groups.items()):
        expert_mean, expert_hw = confidence_interval([r["expert"]["return_mean"] for r in runs])
        final = []
        for r in runs:
            eligible = [rec for rec in r["rounds"] if rec["data"]["expert_labels"] <= 1.2 * budget]
            final.append(eligible[-1]["eval"]["return_mean"])
        mean, hw = confidence_interval(final)
        fmt = lambda m, h: f"{m:.1f}" if math.isnan(h) else f"{m:.1f} ± {h:.1f}"  # noqa: E731
        lines.append(f"| {task} | {kind} | {algo} | {fmt(expert_mean, expert_hw)} | {fmt(mean, hw)} | "
                     f"{mean / expert_mean:.2f} | {len(runs)} |")
    return "\n".join(lines) + "\n"
