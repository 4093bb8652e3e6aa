"""Summarize a multirun: ``python scripts/aggregate.py multirun/2026-01-01/12-00-00``.

Writes ``summary.md`` (mean and 95% confidence interval over seeds) and
``summary.png`` into the multirun directory (or ``--out``), and prints the table.
With ``--doc FILE`` it also writes a results page: the command that produced the
runs, the table, the plot, and per-column counts of groups reaching ``--bar``.
"""

import argparse
import json
import os
import sys
from pathlib import Path

from torchrl_il.evaluation.aggregate import load_results, plot_summary, summarize, to_markdown


def _doc(path: Path, table: str, png: Path, summary, args, n_runs: int) -> None:
    lines = [f"# {args.title}", ""]
    if args.command:
        lines += ["Produced by:", "", "```bash", args.command,
                  f"python scripts/aggregate.py {args.multirun_dir} --doc {path}", "```", ""]
    lines += [f"{n_runs} runs; each cell is the mean ± the half-width of the 95% Student-t "
              f"confidence interval over seeds of `{args.metric}`.", "", table, ""]
    columns = sorted({c for cols in summary.values() for c in cols})
    for c in columns:
        cells = [(row, cols[c]) for row, cols in summary.items() if c in cols]
        reached = [row[0] for row, cell in cells if cell.mean >= args.bar]
        lines.append(f"- {args.column.split('.')[-1]}={c}: {len(reached)} of {len(cells)} groups reach a "
                     f"mean of at least {args.bar}" + (f" ({', '.join(reached)})" if reached else ""))
    lines += ["", f"![{args.title}]({os.path.relpath(png, path.parent)})", ""]
    path.write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--metric", default="eval.normalized_return")
    parser.add_argument("--column", default="data.demo_episodes")
    parser.add_argument("--out", type=Path, default=None, help="folder for summary.md/.png")
    parser.add_argument("--doc", type=Path, default=None, help="also write a results page here")
    parser.add_argument("--title", default="Behavioral cloning against the number of demonstrations")
    parser.add_argument("--command", default=None, help="the multirun command, quoted in --doc")
    parser.add_argument("--bar", type=float, default=0.8, help="level counted in --doc")
    args = parser.parse_args()
    try:
        results = load_results(args.multirun_dir)
        summary = summarize(results, column=args.column, metric=args.metric)
    except (FileNotFoundError, KeyError) as err:
        sys.exit(f"error: {err}")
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
        _doc(args.doc, table, png, summary, args, len(results))
    print(table, end="")
    print(f"{len(results)} runs; wrote {out / 'summary.md'} and {png}")


if __name__ == "__main__":
    main()
