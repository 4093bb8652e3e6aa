"""Summarize a multirun: ``python scripts/aggregate.py multirun/2026-01-01/12-00-00``.

Writes ``summary.md`` (mean and 95% confidence interval over seeds) and
``summary.png`` into the multirun directory (or ``--out``), and prints the table.
With ``--doc FILE`` it also writes a results page: the command that produced the
runs, the table, the plot, and per-column counts of groups reaching ``--bar``.

``--interactive`` summarizes runs that went in rounds (DAgger and its relatives):
normalized return at label budgets, labels needed to reach ``--target``, the
comparison of DAgger with BC, the compute used, and a plot of return against
expert labels. ``--imperfect`` tabulates the same runs by expert kind. With
``--section NAME`` the output replaces the part of ``--doc`` between
``<!-- NAME -->`` and ``<!-- /NAME -->`` (appended if absent), so one page can
hold several generated sections.
"""

import argparse
import json
import math
import os
import shlex
import sys
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_il.evaluation.aggregate import confidence_interval, plot_summary, summarize, to_markdown
from torchrl_il.evaluation.rounds import budget_table, curves, labels_to_target_table, plot_curves
from torchrl_il.io import write_doc_section
from torchrl_il.sweeps import read_sweep


def _doc(path: Path, table: str, png: Path, summary, args, n_runs: int, *, level: str = "#") -> None:
    lines = [f"{level} {args.title}", ""]
    if args.command:
        lines += ["Produced by:", "", "```bash", args.command,
                  f"python scripts/aggregate.py {args.multirun_dir} --doc {args.doc}"
                  + (f" --section {args.section}" if args.section else "")
                  + (f" --note {shlex.quote(args.note)}" if args.note else ""), "```", ""]
    lines += [f"{n_runs} runs; each cell is the mean ± the half-width of the 95% Student-t "
              f"confidence interval over seeds of `{args.metric}`." + (f" {args.note}" if args.note else ""),
              "", table, ""]
    columns = sorted({c for cols in summary.values() for c in cols})
    for c in columns:
        cells = [(row, cols[c]) for row, cols in summary.items() if c in cols]
        reached = [row[0] for row, cell in cells if cell.mean >= args.bar]
        lines.append(f"- {args.column.split('.')[-1]}={c}: {len(reached)} of {len(cells)} groups reach a "
                     f"mean of at least {args.bar}" + (f" ({', '.join(reached)})" if reached else ""))
    lines += ["", f"![{args.title}]({os.path.relpath(png, path.parent)})", ""]
    path.write_text("\n".join(lines))


def _read(root: Path) -> list[tuple[Path, dict]]:
    """The finished runs below ``root``; the jobs without results are named on stderr."""
    contents = read_sweep(root)
    if contents.missing:
        print(contents.missing_line(), file=sys.stderr)
    return contents.runs


def _load_with_config(root: Path) -> list[dict]:
    """The results, each with its run's composed config under ``"config"``."""
    out = []
    for run_dir, res in _read(root):
        file = run_dir / "results.json"
        cfg_file = run_dir / ".hydra" / "config.yaml"
        res["config"] = (OmegaConf.to_container(OmegaConf.load(cfg_file)) if cfg_file.is_file()
                         else res.get("config", {}))
        res["expert_kind"] = res["config"].get("expert", {}).get("kind", "scripted")
        res["results_mtime"] = file.stat().st_mtime
        out.append(res)
    return out


def _compute(results: list[dict]) -> str:
    total = sum(r["time"]["total_s"] for r in results)
    first_start = min(r["results_mtime"] - r["time"]["total_s"] for r in results)
    wall = max(r["results_mtime"] for r in results) - first_start
    return (f"Compute: {len(results)} runs, {total / 3600:.2f} CPU-thread-hours of run time in all "
            f"(sum of `time.total_s`, one thread per job), {wall / 60:.1f} minutes of wall-clock time "
            f"from the first run's start to the last run's end.")


def _comparison(values: dict, baseline: str = "bc", challenger: str = "dagger") -> list[str]:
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


def _interactive(args) -> str:
    results = [r for r in _load_with_config(args.multirun_dir) if "rounds" in r]
    if args.expert:
        results = [r for r in results if r["expert_kind"] == args.expert]
    budgets = tuple(int(b) for b in args.budgets.split(","))
    budgets_md = budget_table(results, budgets)
    target_md, values = labels_to_target_table(results, args.target)
    png = plot_curves(curves(results), args.png or (args.multirun_dir / "rounds.png"), target=args.target)
    lines = [f"## {args.title}", ""]
    if args.command:
        lines += ["Produced by:", "", "```bash", args.command,
                  f"python scripts/aggregate.py {args.multirun_dir} --interactive"
                  + (f" --doc {args.doc}" if args.doc else "")
                  + (f" --section {args.section}" if args.section else "")
                  + (f" --budgets {args.budgets}" if args.budgets != "1000,3000,10000" else "")
                  + (f" --png {args.png}" if args.png else "")
                  + (f' --title "{args.title}"' if args.title else ""), "```", ""]
    lines += [_compute(results), "",
              "Normalized return (mean ± half-width of the 95% Student-t confidence interval over seeds) "
              "at each budget B of expert labels: the last round with between B / 1.2 and 1.2 B labels. "
              "A blank cell: no round of the runs came near B (a gated run that was rarely taken over "
              "collects fewer labels than its share); `(n=k)`: only k seeds had such a round.", "",
              budgets_md, "",
              f"Expert labels at the first round whose evaluation reaches {args.target} normalized return "
              "(mean ± 95% CI over the seeds that reach it; `-`: never within the run).", "", target_md, ""]
    lines += _comparison(values)
    lines += ["", f"![normalized return against expert labels]({os.path.relpath(png, args.doc.parent) if args.doc else png})", ""]
    return "\n".join(lines)


def _imperfect(args) -> str:
    results = [r for r in _load_with_config(args.multirun_dir) if "rounds" in r]
    budget = int(args.budgets.split(",")[-1])
    compute = _compute(results)
    if args.baseline is not None:
        # The same algorithms with the scripted expert, from another multirun.
        keep = {(r["task"], r["algo"]) for r in results}
        results += [r for r in _load_with_config(args.baseline)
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
    lines = [f"## {args.title}", ""]
    if args.command:
        lines += ["Produced by:", "", "```bash", args.command,
                  f"python scripts/aggregate.py {args.multirun_dir} --imperfect"
                  + (f" --baseline {args.baseline}" if args.baseline else "")
                  + (f" --doc {args.doc}" if args.doc else "")
                  + (f" --section {args.section}" if args.section else ""), "```", ""]
    lines += [compute + (" The scripted-expert rows are runs of the baseline multirun." if args.baseline else ""), "",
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--metric", default="eval.normalized_return")
    parser.add_argument("--column", default="data.demo_episodes")
    parser.add_argument("--out", type=Path, default=None, help="folder for summary.md/.png")
    parser.add_argument("--doc", type=Path, default=None, help="also write a results page here")
    parser.add_argument("--section", default=None, help="replace only this generated section of --doc")
    parser.add_argument("--title", default=None)
    parser.add_argument("--command", default=None, help="the multirun command, quoted in --doc")
    parser.add_argument("--note", default=None, help="a sentence on the runs' settings, in --doc")
    parser.add_argument("--bar", type=float, default=0.8, help="level counted in --doc")
    parser.add_argument("--interactive", action="store_true", help="summarize runs in rounds")
    parser.add_argument("--imperfect", action="store_true", help="tabulate runs in rounds by expert kind")
    parser.add_argument("--expert", default=None, help="with --interactive: only runs of this expert kind")
    parser.add_argument("--target", type=float, default=0.95, help="normalized return to reach")
    parser.add_argument("--budgets", default="1000,3000,10000", help="expert-label budgets to tabulate")
    parser.add_argument("--png", type=Path, default=None, help="where the --interactive plot goes")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="with --imperfect: a multirun whose scripted-expert runs join the table")
    args = parser.parse_args()
    try:
        if args.interactive or args.imperfect:
            args.title = args.title or ("Imperfect experts" if args.imperfect else
                                        "Interactive imitation: normalized return against expert labels")
            text = _imperfect(args) if args.imperfect else _interactive(args)
            if args.doc is not None:
                write_doc_section(args.doc, args.section or ("imperfect" if args.imperfect else "interactive"), text)
            print(text, end="")
            return
        args.title = args.title or "Behavioral cloning against the number of demonstrations"
        results = [res for _, res in _read(args.multirun_dir)]
        summary = summarize(results, column=args.column, metric=args.metric)
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    out = args.out or args.multirun_dir
    out.mkdir(parents=True, exist_ok=True)
    table = to_markdown(summary, column=args.column)
    (out / "summary.md").write_text(table)
    (out / "summary.json").write_text(json.dumps(
        [{"group": list(row), **{str(c): vars(cell) for c, cell in cols.items()}}
         for row, cols in summary.items()], indent=1))
    png = plot_summary(summary, (args.doc.with_suffix(".png") if args.doc else out / "summary.png"),
                       ylabel=args.metric.split(".")[-1].replace("_", " "))
    if args.doc is not None:
        if args.section:
            tmp = args.doc.with_name(f".{args.doc.name}.section")
            _doc(tmp, table, png, summary, args, len(results), level="##")
            write_doc_section(args.doc, args.section, tmp.read_text())
            tmp.unlink()
        else:
            _doc(args.doc, table, png, summary, args, len(results))
    print(table, end="")
    print(f"{len(results)} runs; wrote {out / 'summary.md'} and {png}")


if __name__ == "__main__":
    main()
