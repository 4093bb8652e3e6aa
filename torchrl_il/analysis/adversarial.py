"""BC, DAgger and GAIL side by side: normalized return, expert labels and environment steps.

Environment steps count every step taken in the task to produce a run's data: for BC
the expert's steps in its demonstrations (one label each), for DAgger the same plus the
learner's labelled rollouts (every visited state is labelled, so its steps equal its
labels), for GAIL the demonstrations plus the learner's own steps (which nobody labels).
"""

from __future__ import annotations

import math
from collections import defaultdict

from torchrl_il.evaluation.aggregate import confidence_interval

__all__ = ["ALGOS", "algo_label", "comparison_rows", "comparison_table", "gail_curve", "dagger_curve"]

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
