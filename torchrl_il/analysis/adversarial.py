"""BC, DAgger and GAIL side by side: normalized return, expert labels and environment steps.

Environment steps count every step taken in the task to produce a run's data: for BC
the expert's steps in its demonstrations (one label each), for DAgger the same plus the
learner's labelled rollouts (every visited state is labelled, so its steps equal its
labels), for GAIL the demonstrations plus the learner's own steps (which nobody labels).
:func:`adversarial_section` writes the study's section of the results page, and
:func:`plot_comparison` its figure.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

from torchrl_il.evaluation.aggregate import confidence_interval
from torchrl_il.sweeps import read_sweep

__all__ = [
    "ALGOS",
    "COMMANDS",
    "adversarial_section",
    "algo_label",
    "carried_rows",
    "comparison_rows",
    "comparison_table",
    "comparison_verdicts",
    "dagger_curve",
    "gail_curve",
    "load_comparison",
    "plot_comparison",
]

ALGOS = ("bc", "dagger", "gail", "gail+bc")


def algo_label(result: dict) -> str:
    """The run's algorithm, ``gail+bc`` for GAIL with BC pre-training of its actor."""
    if result["algo"] == "gail" and result.get("algo_settings", {}).get("bc_steps", 0) > 0:
        return "gail+bc"
    return result["algo"]


def _env_steps(result: dict) -> int:
    data = result["data"]
    if result["algo"] == "gail":  # data.env_steps: the learner's own steps, besides the demonstrations
        return int(data["expert_labels"]) + int(data["env_steps"])
    # BC: its demonstrations; the interactive algorithms record every step they collected.
    return int(data.get("env_steps", data["expert_labels"]))


def comparison_rows(results: list[dict]) -> list[dict]:
    """One row per (task, algo): final normalized return (mean, 95% CI), labels, steps, seeds."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in results:
        if algo_label(r) in ALGOS:
            groups[(r["task"], algo_label(r))].append(r)
    rows = []
    for (task, algo), runs in sorted(groups.items(), key=lambda kv: (kv[0][0], ALGOS.index(kv[0][1]))):
        mean, half = confidence_interval([float(r["eval"]["normalized_return"]) for r in runs])
        rows.append({
            "task": task, "algo": algo, "mean": mean, "half_width": half, "seeds": len(runs),
            "expert_labels": sum(int(r["data"]["expert_labels"]) for r in runs) / len(runs),
            "env_steps": sum(_env_steps(r) for r in runs) / len(runs),
            "cpu_minutes": sum(r["time"]["total_s"] for r in runs) / len(runs) / 60,
            "per_seed": [float(r["eval"]["normalized_return"]) for r in sorted(runs, key=lambda r: r["seed"])],
        })
    return rows


def comparison_table(rows: list[dict]) -> str:
    """Markdown of :func:`comparison_rows`."""
    lines = ["| task | algo | normalized return | per seed | expert labels | environment steps | minutes per run | seeds |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        cell = f"{row['mean']:.3f}" if math.isnan(row["half_width"]) else f"{row['mean']:.3f} ± {row['half_width']:.3f}"
        per_seed = ", ".join(f"{v:.2f}" for v in row["per_seed"])
        lines.append(f"| {row['task']} | {row['algo']} | {cell} | {per_seed} | {row['expert_labels']:,.0f} | "
                     f"{row['env_steps']:,.0f} | {row['cpu_minutes']:.1f} | {row['seeds']} |")
    return "\n".join(lines) + "\n"


def _mean_curve(points_per_run: list[list[tuple[float, float]]]) -> list[tuple[float, float, float]]:
    n = min(len(p) for p in points_per_run)
    out = []
    for i in range(n):
        xs = [p[i][0] for p in points_per_run]
        mean, half = confidence_interval([p[i][1] for p in points_per_run])
        out.append((sum(xs) / len(xs), mean, 0.0 if math.isnan(half) else half))
    return out


def gail_curve(results: list[dict], task: str, label: str = "gail") -> list[tuple[float, float, float]]:
    """GAIL's (environment steps, mean, CI half-width) of the normalized return at each evaluation."""
    runs = [r for r in results if r["task"] == task and algo_label(r) == label and r.get("evaluations")]
    if not runs:
        return []
    return _mean_curve([
        [(e["env_steps"] + e["expert_labels"], e["normalized_return"]) for e in r["evaluations"]] for r in runs
    ])


def dagger_curve(results: list[dict], task: str) -> list[tuple[float, float, float]]:
    """DAgger's (expert labels = environment steps, mean, CI half-width) at each round."""
    runs = [r for r in results if r["task"] == task and r["algo"] == "dagger" and r.get("rounds")]
    if not runs:
        return []
    return _mean_curve([
        [(rd["data"]["expert_labels"], rd["eval"]["normalized_return"]) for rd in r["rounds"]] for r in runs
    ])


def load_comparison(dirs: Iterable[str | Path]) -> tuple[list[dict], list[str]]:
    """The finished runs' results below each folder, and a line per folder naming its jobs without results.

    Raises:
        FileNotFoundError: a folder does not exist, or no run below any of them completed.
    """
    dirs = list(dirs)
    contents = [read_sweep(d, require=False) for d in dirs]
    results = [r for c in contents for r in c.results]
    if not results:
        raise FileNotFoundError(f"no results.json below {', '.join(map(str, dirs))}: no run there completed")
    return results, [c.missing_line() for c in contents if c.missing]


def comparison_verdicts(rows: list[dict]) -> list[str]:
    """Per task, one line for GAIL (and GAIL with BC pre-training) against BC: the means and their intervals."""
    by = {(r["task"], r["algo"]): r for r in rows}
    lines = []
    for task in sorted({r["task"] for r in rows}):
        bc = by.get((task, "bc"))
        for label, name in (("gail", "GAIL"), ("gail+bc", "GAIL with BC pre-training")):
            gail = by.get((task, label))
            if bc is None or gail is None:
                continue
            verdict = "beats" if gail["mean"] > bc["mean"] else "does not beat"
            overlap = abs(gail["mean"] - bc["mean"]) <= (gail["half_width"] + bc["half_width"])
            lines.append(
                f"- {task}: {name} ({gail['mean']:.3f}) {verdict} BC ({bc['mean']:.3f}) in the mean over seeds, "
                f"from the same {bc['expert_labels']:,.0f} demonstration labels, with "
                f"{gail['env_steps'] - gail['expert_labels']:,.0f} environment steps of its own"
                + ("; the two 95% intervals overlap" if overlap else "; the two 95% intervals are apart")
                + ("; every seed of it is above every seed of BC." if min(gail["per_seed"]) > max(bc["per_seed"])
                   else ".")
            )
    return lines


def plot_comparison(results: list[dict], rows: list[dict], png: str | Path) -> None:
    """Normalized return against environment steps, one panel per task: GAIL's evaluations,
    DAgger's rounds (95% CI bands), BC at its demonstrations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for name, curve, style, color in (("GAIL", gail_curve(results, task), "-", "C0"),
                                          ("GAIL, BC pre-trained", gail_curve(results, task, "gail+bc"), "-.", "C1"),
                                          ("DAgger", dagger_curve(results, task), "--", "C2")):
            if curve:
                xs, ms, hs = zip(*curve)
                ax.plot(xs, ms, style, color=color, marker="o", markersize=3, label=name)
                ax.fill_between(xs, [m - h for m, h in zip(ms, hs)], [m + h for m, h in zip(ms, hs)],
                                color=color, alpha=0.2)
        bc = next((r for r in rows if r["task"] == task and r["algo"] == "bc"), None)
        if bc is not None:
            half = 0 if math.isnan(bc["half_width"]) else bc["half_width"]
            ax.errorbar([bc["env_steps"]], [bc["mean"]], yerr=[[half]],
                        fmt="s", color="black", capsize=3, label="BC (10 demonstrations)")
        ax.set_xscale("log")
        ax.set_xlabel("environment steps (demonstrations included)")
        ax.set_ylabel("normalized return")
        ax.set_title(task)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


#: The sweeps behind the study, and the command that writes its section.
COMMANDS = """OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial
OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial_bc
OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial_dagger
OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial_bcinit
python scripts/adversarial.py multirun/adversarial multirun/adversarial_bc multirun/adversarial_dagger \
multirun/adversarial_bcinit --doc docs/results.md --png docs/adversarial.png"""


def carried_rows(previous_section: str, rows: list[dict]) -> list[str]:
    """The table lines of a previous version of the section whose (task, algo) the runs do not hold.

    What a partial regeneration keeps (the sweeps of some algorithms rerun, the others
    not), shown apart from the new rows, so that no figure of old code passes for new.
    """
    have = {(r["task"], r["algo"]) for r in rows}
    kept = []
    for line in previous_section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if (line.startswith("| ") and len(cells) >= 3 and cells[0] not in ("task", "---")
                and not set(cells[0]) <= {"-"} and (cells[0], cells[1]) not in have):
            kept.append(line.rstrip())
    return kept


def _commands(dirs: list[Path], doc: Path, png: Path | None, carry: bool) -> str:
    """The sweeps of ``dirs`` (each the folder of its preset) and the line that writes the section."""
    sweeps = [f"OMP_NUM_THREADS=1 python scripts/train.py -m +experiment={Path(d).name}" for d in dirs]
    line = (f"python scripts/adversarial.py {' '.join(str(d) for d in dirs)}" + (" --carry" if carry else "")
            + f" --doc {doc}" + (f" --png {png}" if png is not None else ""))
    return "\n".join([*sweeps, line])


def adversarial_section(results: list[dict], *, png: str | Path | None = None, carried: list[str] = (),
                        dirs: list[Path] | None = None, doc: Path = Path("docs/results.md"),
                        carry: bool = False) -> str:
    """The results page's section: the commands, the table of :func:`comparison_rows`, the verdicts,
    and the figure's link when ``png`` is given; ``carried``: rows of a previous version of the
    section (:func:`carried_rows`) in a table of their own. ``dirs`` (with ``doc`` and ``carry``)
    are the sweep folders the section is written from: its commands are theirs; without them,
    the whole study's (:data:`COMMANDS`)."""
    rows = comparison_rows(results)
    commands = COMMANDS if dirs is None else _commands(dirs, doc, None if png is None else Path(png), carry)
    body = (
        "## Adversarial imitation (GAIL with a SAC learner) against BC and DAgger\n\nProduced by:\n\n```bash\n"
        f"{commands}\n```\n\n{len(results)} runs. Each cell is the final normalized return, mean ± the half-width "
        "of the 95% Student-t confidence interval over seeds. Environment steps count every step taken in the task "
        "to produce a run's data: BC's are its demonstrations (each one expert label), DAgger's its "
        "demonstrations and labelled rollouts (every visited state is one label), GAIL's the demonstrations "
        "plus its own unlabelled steps. `minutes per run` is the wall time of one run on one CPU thread, with "
        "two to four jobs sharing the 2 cores, so it is an upper bound.\n\n"
        + comparison_table(rows)
        + "".join(f"\n{line}" for line in comparison_verdicts(rows)) + "\n"
    )
    if carried:
        body += ("Not rerun on this code (the rows of the section's previous version, whose runs this "
                 "regeneration did not repeat; they are not compared with the rows above):\n\n"
                 + comparison_table([]) + "\n".join(carried) + "\n")
    if png is not None:
        body += f"\n![Normalized return against environment steps]({Path(png).name})\n"
    return body
