"""Summarize a multirun: ``python scripts/aggregate.py multirun/2026-01-01/12-00-00``.

Writes ``summary.md`` (mean and 95% confidence interval over seeds) and
``summary.png`` into the multirun directory, and prints the table.
"""

import argparse
import sys
from pathlib import Path

from torchrl_il.evaluation.aggregate import load_results, plot_summary, summarize, to_markdown


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--metric", default="eval.normalized_return")
    parser.add_argument("--column", default="data.demo_episodes")
    parser.add_argument("--out", type=Path, default=None, help="folder for summary.md/.png")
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
    plot_summary(summary, out / "summary.png", ylabel=args.metric.split(".")[-1].replace("_", " "))
    print(table, end="")
    print(f"{len(results)} runs; wrote {out / 'summary.md'} and {out / 'summary.png'}")


if __name__ == "__main__":
    main()
