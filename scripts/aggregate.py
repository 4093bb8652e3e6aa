"""Summarize a multirun: ``python scripts/aggregate.py multirun/2026-01-01/12-00-00``.

Writes ``summary.md``, ``summary.json`` and ``summary.png`` into the multirun directory (or
``--out``) and prints the table; ``--doc`` also writes a results page, or its ``--section``
(:mod:`torchrl_il.evaluation.aggregate`). ``--interactive`` and ``--imperfect`` summarize
runs that went in rounds (:mod:`torchrl_il.evaluation.rounds`).
"""

import argparse
import sys
from pathlib import Path

from torchrl_il.evaluation.aggregate import load_results, summarize, summary_page, write_summary
from torchrl_il.evaluation.rounds import imperfect_section, interactive_section
from torchrl_il.io import write_doc_section


def _on_missing(line: str) -> None:
    print(line, file=sys.stderr)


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
    pick = lambda *names: {k: vars(args)[k] for k in names}  # noqa: E731
    try:
        if args.interactive or args.imperfect:
            if args.imperfect:
                text = imperfect_section(args.multirun_dir, **pick("title", "budgets", "baseline", "doc", "section",
                                                                   "command"), on_missing=_on_missing)
            else:
                text = interactive_section(args.multirun_dir, **pick("title", "target", "budgets", "expert", "png",
                                                                     "doc", "section", "command"), on_missing=_on_missing)
            if args.doc is not None:
                write_doc_section(args.doc, args.section or ("imperfect" if args.imperfect else "interactive"), text)
            print(text, end="")
            return
        results = load_results(args.multirun_dir, on_missing=_on_missing)
        summary = summarize(results, column=args.column, metric=args.metric)
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    out = args.out or args.multirun_dir
    table, png = write_summary(summary, out, **pick("column", "metric"), png=args.doc and args.doc.with_suffix(".png"))
    if args.doc is not None:
        title = args.title or "Behavioral cloning against the number of demonstrations"
        text = summary_page(summary, table, png, n_runs=len(results), title=title, level="##" if args.section else "#",
                            **pick("doc", "multirun_dir", "command", "section", "note", "metric", "column", "bar"))
        if args.section:
            write_doc_section(args.doc, args.section, text)
        else:
            args.doc.write_text(text)
    print(table, end="")
    print(f"{len(results)} runs; wrote {out / 'summary.md'} and {png}")


if __name__ == "__main__":
    main()
