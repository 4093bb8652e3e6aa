"""The sweep behind the learner defaults: one factor at a time around a base point.

Each variant of a factor (the head, the activation, the width and depth, the learning
rate, gradient clipping; for DAgger also the gradient steps per round and the warm
start) is the base point with that one setting changed. A variant runs BC from
:data:`BC_DEMOS` demonstrations and DAgger on its default budget (twice as many rounds
on the locomotion tasks) over the tasks and run seeds of the plan, every job evaluated
on task seeds from :data:`EVAL_SEED`: the seeds the tables in ``docs/`` use (run seeds
0-9, evaluation seeds 0 and up) stay unseen. Each (variant, algorithm, group of tasks) is one Hydra
multirun of ``scripts/train.py`` under ``root/<variant>``, two jobs at a time with one
thread each; started again it skips the finished jobs (:mod:`torchrl_il.sweeps`), so
the sweep can be stopped and resumed. :func:`summarize_variant` keeps what the report
needs of a finished variant as a small JSON file, and :func:`report` tabulates them.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from torchrl_il.evaluation.aggregate import confidence_interval, iqm_over_tasks
from torchrl_il.evaluation.rounds import area_under_curve, labels_to_reach
from torchrl_il.io import atomic_write_json
from torchrl_il.sweeps import read_sweep

__all__ = ["BC_DEMOS", "EVAL_SEED", "FACTORS", "LOCOMOTION", "SCRIPTED", "TASK_FACTORS", "Variant", "plan", "report",
           "run_variant", "summarize_variant", "sweep_command"]

SCRIPTED = ("cartpole_balance", "cartpole_swingup", "pendulum_swingup", "point_mass_easy", "reacher_easy",
            "reacher_hard")
LOCOMOTION = ("cheetah_run", "walker_walk")
#: Demonstrations BC learns from in the sweep (the budget of the BC acceptance).
BC_DEMOS = 25
#: The first evaluation task seed of every sweep job.
EVAL_SEED = 10_000
#: The first run seed of the sweep.
RUN_SEED = 100

#: factor -> level -> the overrides that set it (an empty list: the code's default, the
#: base point's level; a level that was the default once names its setting, so its
#: summary stays true after the default moves).
FACTORS: dict[str, dict[str, tuple[str, ...]]] = {
    "head": {"gaussian_lb1e-4": ("policy=gaussian", "policy.scale_lb=1e-4"), "gaussian_lb0.3": ("policy=gaussian", "policy.scale_lb=0.3"),
             "deterministic": ("policy=deterministic",)},
    "activation": {"relu": (), "gelu": ("policy.activation=gelu",), "tanh": ("policy.activation=tanh",)},
    "width": {"2x256": (), "2x512": ("policy.num_cells=[512,512]",), "3x256": ("policy.num_cells=[256,256,256]",)},
    "lr": {"1e-3": (), "3e-4": ("train.lr=3e-4",), "3e-3": ("train.lr=3e-3",)},
    "grad_clip": {"none": (), "1.0": ("train.grad_clip=1.0",)},
    "batch_size": {"256": (), "512": ("train.batch_size=512",)},
    "lr_schedule": {"auto": (), "constant": ("train.lr_schedule=constant",), "cosine": ("train.lr_schedule=cosine",)},
    "steps_per_round": {"600": (), "300": ("algo.steps_per_round=300",), "1000": ("algo.steps_per_round=1000",)},
    "warm_start": {"warm": (), "cold": ("algo.warm_start=false",)},
    "normalizers": {"frozen": (), "refit": ("algo.refit_normalizers=true",)},
    "bc_steps": {"3000": (), "10000": ("train.steps=10000",)},
}
#: The task defaults' factors: each is swept on the tasks whose default it is (``"task"``
#: is the task's own default, the other level the setting of the other tasks).
TASK_FACTORS: dict[str, tuple[tuple[str, ...], dict[str, tuple[str, ...]]]] = {
    "task_angles": (("reacher_easy", "reacher_hard"), {"task": (), "raw": ("backbone.angles=raw",)}),
    "task_episode_steps": (("reacher_easy", "reacher_hard"), {"task": (), "250": ("algo.episode_steps=250",)}),
}
#: The factors that only an algorithm in rounds reads, and those that only one-shot BC reads.
_ROUNDS_ONLY = ("steps_per_round", "warm_start", "normalizers", "task_episode_steps")
_BC_ONLY = ("bc_steps",)


@dataclass(frozen=True)
class Variant:
    """The base point with one factor set to one level."""

    factor: str
    level: str
    overrides: tuple[str, ...]
    algos: tuple[str, ...]
    #: the tasks it runs on; ``None``: those of the sweep.
    tasks: tuple[str, ...] | None = None

    @property
    def name(self) -> str:
        return f"{self.factor}={self.level}"

    @property
    def folder(self) -> str:
        """The variant's folder and summary name (no ``=``, which a Hydra override cannot hold)."""
        return f"{self.factor}--{self.level}"

    def folder_at(self, base: tuple[str, ...] = ()) -> str:
        """:attr:`folder` around a base point: the code's, or ``base`` named after its overrides
        (``("policy.scale_lb=0.3",)`` gives ``activation--gelu__scale_lb-0.3``)."""
        if not base:
            return self.folder
        def slug(override: str) -> str:
            key, _, value = override.partition("=")
            return f"{key.split('.')[-1]}-{value}".replace("/", "-")

        return self.folder + "__" + "_".join(slug(o) for o in base)


def plan(factors: tuple[str, ...] | None = None) -> list[Variant]:
    """The variants of ``factors`` (by default the learner's, :data:`FACTORS`), each factor's
    levels in order; the task defaults' factors (:data:`TASK_FACTORS`) are named explicitly."""
    valid = [*FACTORS, *TASK_FACTORS]
    unknown = sorted(set(factors or ()) - set(valid))
    if unknown:
        raise ValueError(f"unknown factor {unknown[0]!r}; valid factors: {', '.join(valid)}")
    out = []
    for factor in factors or tuple(FACTORS):
        algos = ("dagger",) if factor in _ROUNDS_ONLY else ("bc",) if factor in _BC_ONLY else ("bc", "dagger")
        tasks, levels = TASK_FACTORS[factor] if factor in TASK_FACTORS else (None, FACTORS[factor])
        out += [Variant(factor, level, overrides, algos, tasks) for level, overrides in levels.items()]
    return out


def sweep_command(variant: Variant, tasks: tuple[str, ...], algo: str, seeds: int, root: Path,
                  base: tuple[str, ...] = (), *, locomotion: bool = False) -> list[str]:
    """The multirun of one variant and one algorithm over ``tasks`` (all scripted or all locomotion).

    BC trains once on :data:`BC_DEMOS` demonstrations; DAgger runs its default rounds,
    twice as many on the locomotion tasks.
    """
    seed_list = ",".join(str(RUN_SEED + i) for i in range(seeds))
    budget = [f"data.num_demos={BC_DEMOS}"] if algo == "bc" else (["algo.rounds=20"] if locomotion else [])
    return [sys.executable, "scripts/train.py", "-m", f"algo={algo}", *base, *variant.overrides, *budget,
            f"env={','.join(tasks)}", f"seed={seed_list}",
            f"eval.seed={EVAL_SEED}", "logger=none", "train.progress=false", "train.threads=1",
            "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
            f"hydra.sweep.dir={root / variant.folder_at(base)}", "hydra.sweep.subdir=${env.name}_${algo.name}_s${seed}"]


def run_variant(variant: Variant, *, tasks: tuple[str, ...], seeds: int, root: Path,
                base: tuple[str, ...] = (), cwd: Path | None = None, algos: tuple[str, ...] | None = None) -> None:
    """Runs (or resumes) one variant: a multirun per algorithm and group of tasks (scripted, locomotion).

    A variant of a task default runs on its own tasks, whatever ``tasks`` says; ``algos``
    keeps only those of the variant's algorithms (a first screen with BC alone, say).
    """
    tasks = variant.tasks or tasks
    groups = [tuple(t for t in tasks if t not in LOCOMOTION), tuple(t for t in tasks if t in LOCOMOTION)]
    for algo in (a for a in variant.algos if algos is None or a in algos):
        for group, locomotion in zip(groups, (False, True)):
            if not group:
                continue
            command = sweep_command(variant, group, algo, seeds, root, base, locomotion=locomotion)
            done = subprocess.run(command, cwd=cwd)
            if done.returncode != 0:
                raise RuntimeError(f"the sweep of {variant.name} ({algo} on {', '.join(group)}) failed "
                                   f"(exit {done.returncode})")


def summarize_variant(variant: Variant, root: Path, out: Path, base: tuple[str, ...] = ()) -> Path:
    """The finished jobs of a variant as ``out/<variant>.json``: per job its final return,
    disagreement and labels, and for DAgger reach and hold (0.95) and the area under its curve."""
    jobs = []
    for run in read_sweep(root / variant.folder_at(base)).run_dirs:
        r = run.results
        job = {"task": r["task"], "algo": r["algo"], "seed": r["seed"],
               "normalized_return": r["eval"]["normalized_return"],
               "disagreement_rate": r["eval"]["disagreement_rate"], "expert_labels": r["data"]["expert_labels"]}
        if "rounds" in r:
            hold = labels_to_reach(r, 0.95)
            job |= {"hold_labels": None if math.isinf(hold.labels) else hold.labels, "hold_confirmed": hold.confirmed,
                    "auc": area_under_curve(r)}
        jobs.append(job)
    path = Path(out) / f"{variant.folder_at(base)}.json"
    atomic_write_json({"factor": variant.factor, "level": variant.level, "overrides": list(variant.overrides),
                       "base": list(base), "jobs": jobs}, path)
    return path


def report(summaries: list[Path]) -> str:
    """Markdown: per algorithm and group of tasks (scripted, locomotion), per factor and level,
    the mean final normalized return (95% CI over seeds) on each task, the mean over the
    group's tasks, their IQM with its stratified-bootstrap interval, for DAgger how many
    runs reach and hold 0.95 with the hold confirmed (the run going on to twice the
    labels of the first round of the hold), and the base point
    each variant changed. Each group is its own table, so that a row's aggregates cover
    the same tasks as the other rows of its table."""
    rows = [json.loads(Path(p).read_text()) for p in summaries]
    present = sorted({j["task"] for row in rows for j in row["jobs"]})
    others = tuple(t for t in present if t not in SCRIPTED + LOCOMOTION)
    groups = [("scripted tasks", SCRIPTED + others), ("locomotion tasks", LOCOMOTION)]
    lines = []
    for algo in ("bc", "dagger"):
        for group, names in groups:
            tasks = [t for t in names if t in present]
            table = [_report_row(row, algo, tasks) for row in rows]
            table = [line for line in table if line is not None]
            if not table:
                continue
            holds = ["holds 0.95 (confirmed)"] if algo == "dagger" else []
            header = ["factor", "level", *tasks, "mean over tasks", "IQM over tasks [95% CI]", *holds, "seeds",
                      "base point"]
            lines += [f"### {algo}, {group}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header),
                      *table, ""]
    return "\n".join(lines)


def _report_row(row: dict, algo: str, tasks: list[str]) -> str | None:
    per_task = defaultdict(list)
    for j in row["jobs"]:
        if j["algo"] == algo and j["task"] in tasks:
            per_task[j["task"]].append(j["normalized_return"])
    if not per_task:
        return None
    cells, means = [], []
    for task in tasks:
        if not per_task[task]:
            cells.append("")
            continue
        mean, half = confidence_interval(per_task[task])
        means.append(mean)
        cells.append(f"{mean:.3f}" if math.isnan(half) else f"{mean:.3f} ± {half:.3f}")
    ran = {t: v for t, v in per_task.items() if v}
    seeds = min(len(v) for v in ran.values())
    iqm = iqm_over_tasks({"row": ran})["row"]
    base = " ".join(f"`{o}`" for o in row.get("base", [])) or "the code's"
    holds = []
    if algo == "dagger":
        mine = [j for j in row["jobs"] if j["algo"] == algo and j["task"] in tasks]
        held = sum(j.get("hold_labels") is not None and bool(j.get("hold_confirmed")) for j in mine)
        holds = [f"{held} of {len(mine)}"]
    return "| " + " | ".join([row["factor"], row["level"], *cells, f"{sum(means) / len(means):.3f}", str(iqm),
                              *holds, str(seeds), base]) + " |"
