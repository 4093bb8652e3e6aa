"""The non-Markovian study: memory, history windows, recurrence, and copycat behaviour.

Reads the ``results.json`` of multiruns and their Hydra configs (:class:`~torchrl_il.run_dir.RunDir`), groups the runs
by what they vary: the backbone (``mlp``, ``history`` with its length, ``lstm``,
``gru``), the expert (scripted, delayed, smoothed), what the learner sees (full
observations or velocities hidden, with or without the previous action), and the
mitigation (action dropout, DAgger). Every figure is a mean and the half-width of
its 95% Student-t confidence interval over seeds. :data:`SECTIONS` writes each
study's section of the results page, and its figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from torchrl_il.evaluation.aggregate import confidence_interval
from torchrl_il.run_dir import NoRunsSelectedError
from torchrl_il.sweeps import read_sweep

__all__ = [
    "COPYCAT_COMMANDS",
    "DOC_SECTIONS",
    "SECTIONS",
    "Group",
    "Run",
    "backbone_label",
    "copycat_rows",
    "chunks_section",
    "copycat_section",
    "group_runs",
    "history_section",
    "load_runs",
    "memory_section",
    "significant_drop",
]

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
    return [Run(run.path, run.results, run.config or {}) for run in read_sweep(multirun_dir).run_dirs]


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


# -- the results page's sections -------------------------------------------------------


def _fmt(mean: float, half: float, digits: int = 3) -> str:
    if math.isnan(mean):
        return "-"
    return f"{mean:.{digits}f}" if math.isnan(half) else f"{mean:.{digits}f} ± {half:.{digits}f}"


def _pct(mean: float, half: float) -> str:
    return f"{100 * mean:.0f}%" if math.isnan(half) else f"{100 * mean:.0f}% ± {100 * half:.0f}"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def memory_section(multirun_dir: str | Path, *, doc: str | Path | None = None,
                   png: str | Path | None = None) -> str:
    """Success on ``point_mass_cue`` by backbone (``+experiment=memory``): the page section, and with ``png`` its figure.

    Args:
        multirun_dir: the folder of the runs, named as given in the section's command.
        doc: the results page the command line names (``docs/results.md`` when ``None``).
        png: where the bar chart goes (none drawn when ``None``).

    Returns:
        The markdown section.

    Raises:
        NoRunsSelectedError: no ``point_mass_cue`` run below ``multirun_dir``.
    """
    runs = [r for r in load_runs(multirun_dir) if r.result["task"] == "point_mass_cue"]
    if not runs:
        raise NoRunsSelectedError(f"no point_mass_cue runs below {multirun_dir}")
    groups = group_runs(runs, lambda r: (backbone_label(r.backbone),),
                        {"success": "eval.success_rate", "return": "eval.normalized_return",
                         "val_loss": "eval.val_loss"})
    cfg = runs[0].cfg
    lines = [
        "## Memory: the cue task",
        "",
        "Produced by:",
        "",
        "```bash",
        "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=memory",
        f"python scripts/nonmarkov.py memory {multirun_dir} --doc {doc or 'docs/results.md'} --png {png or 'docs/memory.png'}",
        "```",
        "",
        f"`point_mass_cue`: the goal (left or right) is shown for the first steps while the task holds the mass "
        "still, then the cue is zero; nothing in the physical state tells the goal afterwards (docs/tasks.md). "
        f"BC from {runs[0].result['data']['demo_episodes']} demonstrations, {cfg['train']['steps']} gradient steps "
        f"of {cfg['train']['batch_size']} transitions for every backbone (the recurrent ones on whole episodes "
        f"from their first step); success over {runs[0].result['eval']['episodes']} evaluation episodes "
        "with the deterministic rule, mean ± 95% CI over seeds.",
        "",
        "| backbone | seeds | success | success per seed | normalized return | validation loss |",
        "|---|---|---|---|---|---|",
    ]
    by_label = {}
    for g in groups:
        label = g.key[0]
        by_label[label] = g
        per_seed = ", ".join(f"{100 * v:.0f}%" for v in g.values["success"])
        lines.append(f"| {label} | {g.seeds} | {_pct(*g.stat('success'))} | {per_seed} | "
                     f"{_fmt(*g.stat('return'))} | {_fmt(*g.stat('val_loss'), 2)} |")
    lines.append("")
    for label, test, bound in (("mlp", "at most", 0.6), ("lstm", "at least", 0.9), ("gru", "at least", 0.9)):
        if label in by_label:
            mean = by_label[label].stat("success")[0]
            ok = mean <= bound if test == "at most" else mean >= bound
            lines.append(f"- {label} (Markov)" if label == "mlp" else f"- {label}")
            lines[-1] += f": success {100 * mean:.0f}%, {test} {100 * bound:.0f}%: {'yes' if ok else 'no'}."
    for label in (k for k in by_label if k.startswith("history")):
        lines.append(f"- {label}: success {100 * by_label[label].stat('success')[0]:.0f}%.")
    if png:
        plt = _plt()
        fig, ax = plt.subplots(figsize=(6, 3.6))
        labels = list(by_label)
        for i, label in enumerate(labels):
            g = by_label[label]
            mean, half = g.stat("success")
            ax.bar(i, mean, yerr=0 if math.isnan(half) else half, capsize=4, color="tab:blue", alpha=0.6)
            ax.scatter([i] * g.seeds, g.values["success"], color="black", s=12, zorder=3)
        ax.axhline(0.5, color="0.5", ls=":", lw=1)
        ax.set_xticks(range(len(labels)), labels)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate")
        ax.set_title("point_mass_cue: BC by backbone (bars: mean, 95% CI; dots: seeds)")
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        plt.close(fig)
        lines += ["", f"![success by backbone on the cue task]({Path(png).name})"]
    return "\n".join(lines) + "\n"


def history_section(multirun_dir: str | Path, *, doc: str | Path | None = None,
                    png: str | Path | None = None) -> str:
    """Validation error and return against the history length, beside the recurrent backbones.

    For the delayed and the smoothed expert (``+experiment=nonmarkov`` and
    ``nonmarkov_recurrent``); arguments and return as :func:`memory_section`.
    """
    runs = load_runs(multirun_dir)
    expert_of = lambda r: r.cfg.get("expert", {}).get("kind", "scripted")  # noqa: E731
    groups = group_runs(runs, lambda r: (r.result["task"], expert_of(r), backbone_label(r.backbone)),
                        {"val_loss": "eval.val_loss", "val_error": "eval.val_action_error",
                         "return": "eval.normalized_return"})
    cfg = runs[0].cfg
    lines = [
        "## Non-Markovian experts: history length and recurrence",
        "",
        "Produced by:",
        "",
        "```bash",
        "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=nonmarkov",
        "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=nonmarkov_recurrent",
        f"python scripts/nonmarkov.py history {multirun_dir} --doc {doc or 'docs/results.md'} --png {png or 'docs/history.png'}",
        "```",
        "",
        "The delayed expert acts on the observation of 4 steps earlier; the smoothed one outputs a moving "
        "average of its actions (weight 0.8 on the previous). Neither is a function of the current "
        f"observation. BC from {runs[0].result['data']['demo_episodes']} demonstrations, "
        f"{cfg['train']['steps']} gradient steps, each backbone under the Gaussian head. On 2 held-out "
        "demonstrations: the validation loss (negative log-likelihood per transition; a sharp Gaussian makes "
        "it dominated by a few held-out transitions) and the validation action error (mean absolute error "
        "of the deterministic action against the label, the figure the conclusions below use); lower is "
        "better. Mean ± 95% CI over seeds.",
        "",
        "| task | expert | backbone | seeds | validation loss | validation action error | normalized return |",
        "|---|---|---|---|---|---|---|",
    ]
    for g in groups:
        lines.append(f"| {g.key[0]} | {g.key[1]} | {g.key[2]} | {g.seeds} | {_fmt(*g.stat('val_loss'), 2)} | "
                     f"{_fmt(*g.stat('val_error'), 4)} | {_fmt(*g.stat('return'))} |")
    lines.append("")
    panels = sorted({(g.key[0], g.key[1]) for g in groups})
    for task, expert in panels:
        hist = [g for g in groups if g.key[:2] == (task, expert) and g.key[2].startswith("history")]
        if not hist:
            continue
        ks = [int(g.key[2].split("=")[1]) for g in hist]
        losses = [g.stat("val_error") for g in hist]
        if any(math.isnan(m) for m, _ in losses):
            lines.append(f"- {task}, {expert} expert: runs without a validation action error; rerun them.")
            continue
        best = min(range(len(hist)), key=lambda i: losses[i][0])
        bound = losses[best][0] + (0 if math.isnan(losses[best][1]) else losses[best][1])
        enough = min(k for k, (m, _) in zip(ks, losses) if m <= bound)
        returns = [g.stat("return")[0] for g in hist]
        k1 = dict(zip(ks, hist)).get(1)
        rec = {g.key[2]: g for g in groups if g.key[:2] == (task, expert) and g.key[2] in ("lstm", "gru")}
        markov = f", k=1: {losses[ks.index(1)][0]:.4f}" if 1 in ks else ""
        text = (f"- {task}, {expert} expert: the validation action error is lowest at k={ks[best]} "
                f"({losses[best][0]:.4f}{markov})")
        text += (f"; it stops improving from k={enough} on (the first k within the best "
                f"one's interval). Best return at k={ks[max(range(len(hist)), key=lambda i: returns[i])]} "
                f"({max(returns):.3f})")
        if k1 is not None:
            text += f", k=1 (Markov) {k1.stat('return')[0]:.3f}"
        for name, g in rec.items():
            text += f"; {name}: action error {g.stat('val_error')[0]:.4f}, return {g.stat('return')[0]:.3f}"
        lines.append(text + ".")
    if png:
        plt = _plt()
        fig, axes = plt.subplots(len(panels), 2, figsize=(10, 3.2 * len(panels)), squeeze=False)
        for row, (task, expert) in enumerate(panels):
            hist = [g for g in groups if g.key[:2] == (task, expert) and g.key[2].startswith("history")]
            ks = [int(g.key[2].split("=")[1]) for g in hist]
            for col, metric, name in ((0, "val_error", "validation action error"), (1, "return", "normalized return")):
                ax = axes[row, col]
                stats = [g.stat(metric) for g in hist]
                ax.errorbar(ks, [m for m, _ in stats], yerr=[0 if math.isnan(h) else h for _, h in stats],
                            marker="o", capsize=3, label="history k")
                for color, name_rec in (("tab:red", "lstm"), ("tab:green", "gru")):
                    g = next((g for g in groups if g.key == (task, expert, name_rec)), None)
                    if g is not None:
                        m, h = g.stat(metric)
                        ax.axhline(m, color=color, ls="--", label=name_rec)
                        if not math.isnan(h):
                            ax.axhspan(m - h, m + h, color=color, alpha=0.1)
                ax.set_xscale("log", base=2)
                ax.set_xticks(ks, [str(k) for k in ks])
                ax.set_xlabel("history length k")
                ax.set_ylabel(name)
                ax.set_title(f"{task}, {expert} expert")
                ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        plt.close(fig)
        lines += ["", f"![validation loss and return against the history length]({Path(png).name})"]
    return "\n".join(lines) + "\n"


#: The runs of the copycat study: the grid, then the mitigations where the nuisance costs
#: return (the Makefile's ``nonmarkov-results`` runs the same).
COPYCAT_COMMANDS = (
    "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=copycat",
    "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=copycat backbone.previous_action=true "
    "loss.action_dropout=0.5",
    "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=copycat env=point_mass_easy "
    "backbone.previous_action=true loss.action_dropout=0.9",
    "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=copycat_mitigation env=point_mass_easy",
    "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=copycat_mitigation env=cartpole_balance "
    "backbone=history backbone.observation=no_velocity",
    "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=copycat_mitigation env=point_mass_easy "
    "backbone=mlp algo.rounds=10 hydra.sweep.dir=multirun/copycat/point_mass_easy_dagger20k",
    "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=copycat_mitigation env=point_mass_easy "
    "backbone=history backbone.observation=no_velocity algo.rounds=10 "
    "hydra.sweep.dir=multirun/copycat/point_mass_easy_dagger20k",
)


def copycat_section(multirun_dir: str | Path, *, doc: str | Path | None = None,
                    png: str | Path | None = None) -> str:
    """Return with and without the previous-action nuisance, and what each mitigation recovers.

    For ``+experiment=copycat`` and the mitigation runs (:data:`COPYCAT_COMMANDS`);
    arguments and return as :func:`memory_section`.
    """
    runs = load_runs(multirun_dir)
    rows = copycat_rows(runs)
    mitigations = sorted({c for r in rows for c in r["columns"] if c not in ("without", "with")})
    demos = runs[0].result["data"].get("demo_episodes")
    lines = [
        "## Causal confusion: the previous action as an input",
        "",
        "Produced by:",
        "",
        "```bash",
        *COPYCAT_COMMANDS,
        f"python scripts/nonmarkov.py copycat {multirun_dir} --doc {doc or 'docs/results.md'} --png {png or 'docs/copycat.png'}",
        "```",
        "",
        f"BC from {demos} demonstrations, the learner seeing the full observation or the observation without "
        "its velocity entries, with the current inputs (`mlp`) or a window of the last 2 (`history k=2`); "
        "`with`: the previous executed action appended to the inputs (zero at an episode's start). A drop is "
        "significant when the 95% intervals of `without` and `with` do not overlap. Mitigations, with the "
        "nuisance present: `action dropout p` zeroes the previous action in a fraction p of the training "
        "examples (BC, same data and steps); `dagger (mix per episode, N labels)` runs DAgger, the expert "
        "driving the first round's episodes and the learner every later one (whole episodes: per-step "
        "mixing would make action histories that never occur when the learner drives alone), 2000 labels "
        "and 600 gradient steps per round: 10k labels is BC's budget, 20k twice it. Normalized return, mean ± 95% CI over seeds; in brackets, the "
        "share of the `without` return that a mitigation recovers.",
        "",
        "| " + " | ".join(["task", "observation", "backbone", "without", "with", "significant drop",
                           *mitigations]) + " |",
        "|---|---|---|---|---|---|" + "---|" * len(mitigations),
    ]
    for row in rows:
        cols = row["columns"]
        cells = [_fmt(*confidence_interval(cols[c])) if c in cols else "" for c in ("without", "with")]
        mit = []
        for name in mitigations:
            if name in cols:
                mit.append(f"{_fmt(*confidence_interval(cols[name]))} ({100 * row['recovery'][name]:.0f}%)")
            else:
                mit.append("")
        lines.append("| " + " | ".join([row["task"], row["observation"], row["backbone"], *cells,
                                        "yes" if row["drop"] else "no", *mit]) + " |")
    lines.append("")
    dropped = [r for r in rows if r["drop"]]
    tasks = sorted({r["task"] for r in rows})
    if not dropped:
        lines.append(f"- No setting shows a significant drop from the nuisance (tasks {', '.join(tasks)}; "
                     "full observations and velocities hidden; mlp and history k=2).")
    for r in dropped:
        best = max(r["recovery"].items(), key=lambda kv: kv[1], default=None)
        text = f"- {r['task']}, {r['observation']}, {r['backbone']}: significant drop"
        if best is None:
            text += "; no mitigation run."
        else:
            text += (f"; best mitigation {best[0]} recovers {100 * best[1]:.0f}% of the return without the "
                     f"nuisance (at least 90%: {'yes' if best[1] >= 0.9 else 'no'}).")
        lines.append(text)
    for task in tasks:
        if not any(r["drop"] for r in rows if r["task"] == task):
            lines.append(f"- {task}: no setting shows a significant drop.")
    if png:
        plt = _plt()
        columns = ["without", "with", *mitigations]
        fig, ax = plt.subplots(figsize=(max(8, 1.1 * len(rows)) + 3, 4))
        width = 0.8 / len(columns)
        for j, name in enumerate(columns):
            xs, ys, errs = [], [], []
            for i, row in enumerate(rows):
                if name in row["columns"]:
                    m, h = confidence_interval(row["columns"][name])
                    xs.append(i + (j - (len(columns) - 1) / 2) * width)
                    ys.append(m)
                    errs.append(0 if math.isnan(h) else h)
            ax.bar(xs, ys, width, yerr=errs, capsize=2, label=name)
        ax.set_xticks(range(len(rows)), [f"{r['task']}\n{r['observation']}\n{r['backbone']}" for r in rows],
                      fontsize=7)
        ax.set_ylabel("normalized return")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_title("BC with and without the previous action among the inputs")
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        plt.close(fig)
        lines += ["", f"![return with and without the previous-action nuisance]({Path(png).name})"]
    return "\n".join(lines) + "\n"


def _chunk_of(run: Run) -> int:
    return int((run.cfg.get("policy") or {}).get("chunk") or 1)


def _expert_of(run: Run) -> str:
    return run.cfg.get("expert", {}).get("kind", "scripted")


def chunks_section(multirun_dir: str | Path, *, doc: str | Path | None = None,
                   png: str | Path | None = None, history: str | Path | None = None) -> str:
    """Validation error and return against the chunk length k (``+experiment=chunking``).

    Beside each task and expert, with ``history`` (the history study's multirun), the
    Markov backbone of that study and its history window of lowest validation action
    error. Other arguments and the return as :func:`memory_section`.

    Raises:
        NoRunsSelectedError: no run below ``multirun_dir``.
    """
    runs = load_runs(multirun_dir)
    if not runs:
        raise NoRunsSelectedError(f"no runs below {multirun_dir}")
    metrics = {"val_error": "eval.val_action_error", "return": "eval.normalized_return"}
    groups = sorted(group_runs(runs, lambda r: (r.result["task"], _expert_of(r), _chunk_of(r)), metrics),
                    key=lambda g: g.key)
    beside: dict[tuple[str, str], list[tuple[str, Group]]] = {}
    if history is not None:
        hist = group_runs(load_runs(history), lambda r: (r.result["task"], _expert_of(r), backbone_label(r.backbone)),
                          metrics)
        for task, expert in {g.key[:2] for g in groups}:
            windows = [g for g in hist if g.key[:2] == (task, expert) and g.key[2].startswith("history")]
            if windows:
                best = min(windows, key=lambda g: g.stat("val_error")[0])
                beside[(task, expert)] = [(g.key[2], g) for g in windows if g.key[2] == "history k=1"] + \
                    ([(f"{best.key[2]} (lowest error)", best)] if best.key[2] != "history k=1" else [])
    cfg = runs[0].cfg
    history_cmd = f" --history {history}" if history is not None else ""
    lines = [
        "## Non-Markovian experts: action chunks",
        "",
        "Produced by:",
        "",
        "```bash",
        "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=chunking",
        f"python scripts/nonmarkov.py chunks {multirun_dir}{history_cmd} --doc {doc or 'docs/results.md'} "
        f"--png {png or 'docs/chunking.png'}",
        "```",
        "",
        "The experts of the history study (the delayed one acts on the observation of 4 steps earlier, the "
        "smoothed one outputs a moving average of its actions). BC from "
        f"{runs[0].result['data']['demo_episodes']} demonstrations, {cfg['train']['steps']} gradient steps, "
        "the Markov backbone under the Gaussian head predicting the next k actions (`policy.chunk=k`; targets "
        "the next k labels of the episode, masked past its end) and executing them receding-horizon, the whole "
        "chunk before planning again. Validation action error: the mean absolute error of the deterministic "
        "chunk against the labels on 2 held-out demonstrations, over every unmasked step of the chunk (so a "
        "longer chunk is scored on steps further ahead). Mean ± 95% CI over seeds."
        + (" Beside them, from the history study's runs (the same demonstrations, budget and seeds): the "
           "history backbone at k=1 (the Markov learner) and at the window of lowest validation action error "
           "(its error is of one action)." if beside else ""),
        "",
        "| task | expert | learner | seeds | validation action error | normalized return |",
        "|---|---|---|---|---|---|",
    ]
    for g in groups:
        lines.append(f"| {g.key[0]} | {g.key[1]} | chunk k={g.key[2]} | {g.seeds} | "
                     f"{_fmt(*g.stat('val_error'), 4)} | {_fmt(*g.stat('return'))} |")
        last = g is groups[-1] or groups[groups.index(g) + 1].key[:2] != g.key[:2]
        if last:
            for label, h in beside.get(g.key[:2], []):
                lines.append(f"| {g.key[0]} | {g.key[1]} | {label} | {h.seeds} | "
                             f"{_fmt(*h.stat('val_error'), 4)} | {_fmt(*h.stat('return'))} |")
    lines.append("")
    panels = sorted({g.key[:2] for g in groups})
    for task, expert in panels:
        chunked = [g for g in groups if g.key[:2] == (task, expert)]
        top = max(chunked, key=lambda g: g.stat("return")[0])
        one = next((g for g in chunked if g.key[2] == 1), None)
        text = f"- {task}, {expert} expert: best return at k={top.key[2]} ({_fmt(*top.stat('return'))})"
        if one is not None and one is not top:
            mean, half = one.stat("return")
            top_mean, top_half = top.stat("return")
            apart = not (math.isnan(half) or math.isnan(top_half)) and top_mean - top_half > mean + half
            text += f", k=1 {_fmt(mean, half)} ({'intervals apart' if apart else 'intervals overlap'})"
        for label, h in beside.get((task, expert), []):
            text += f"; {label}: {_fmt(*h.stat('return'))}"
        lines.append(text + ".")
    if png:
        plt = _plt()
        fig, axes = plt.subplots(len(panels), 2, figsize=(10, 3.2 * len(panels)), squeeze=False)
        for row, (task, expert) in enumerate(panels):
            chunked = [g for g in groups if g.key[:2] == (task, expert)]
            ks = [g.key[2] for g in chunked]
            for col, metric, name in ((0, "val_error", "validation action error"), (1, "return", "normalized return")):
                ax = axes[row, col]
                stats = [g.stat(metric) for g in chunked]
                ax.errorbar(ks, [m for m, _ in stats], yerr=[0 if math.isnan(h) else h for _, h in stats],
                            marker="o", capsize=3, label="chunk k")
                for color, (label, h) in zip(("tab:gray", "tab:green"), beside.get((task, expert), [])):
                    m, half = h.stat(metric)
                    ax.axhline(m, color=color, ls="--", label=label)
                    if not math.isnan(half):
                        ax.axhspan(m - half, m + half, color=color, alpha=0.1)
                ax.set_xscale("log", base=2)
                ax.set_xticks(ks, [str(k) for k in ks])
                ax.set_xlabel("chunk length k")
                ax.set_ylabel(name)
                ax.set_title(f"{task}, {expert} expert")
                ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        plt.close(fig)
        lines += ["", f"![validation error and return against the chunk length]({Path(png).name})"]
    return "\n".join(lines) + "\n"


#: Study name -> the function writing its section.
SECTIONS = {"memory": memory_section, "history": history_section, "copycat": copycat_section,
            "chunks": chunks_section}
#: Study name -> the name of its section in the results page.
DOC_SECTIONS = {"memory": "nonmarkov-memory", "history": "nonmarkov-history", "copycat": "nonmarkov-copycat",
                "chunks": "nonmarkov-chunks"}
