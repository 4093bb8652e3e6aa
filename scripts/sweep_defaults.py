"""Run or report the sweep behind the learner defaults (:mod:`torchrl_il.analysis.defaults`).

    python scripts/sweep_defaults.py run --factors head              # resumable
    python scripts/sweep_defaults.py run --base policy=deterministic --factors activation,width,lr --algos bc
    python scripts/sweep_defaults.py report --doc docs/defaults.md
    python scripts/sweep_defaults.py acceptance --checks dagger,bc,labels --doc docs/defaults.md   # keeps docs/defaults/acceptance/<check>.json once a check is complete

``acceptance`` runs the defaults with no preset on the acceptance seeds 0-9
(:mod:`torchrl_il.analysis.acceptance`, resumable; ``--report-only`` reads finished runs)
and prints each check's verdict.

``run`` runs each variant's multiruns under ``--root`` and keeps its summary in
``--summaries`` (small JSON files, one per variant); ``report`` tabulates the summaries.
"""

import argparse
import sys
from pathlib import Path

from torchrl_il.analysis.acceptance import acceptance_report, check_names, run_check, summarize_check
from torchrl_il.analysis.defaults import LOCOMOTION, SCRIPTED, plan, report, run_variant, summarize_variant
from torchrl_il.io import write_doc_section

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run (or resume) the variants of some factors")
    run.add_argument("--factors", default=None, help="comma-separated factors (default: all)")
    run.add_argument("--levels", default=None, help="comma-separated: of the factors' levels, only these")
    run.add_argument("--base", default="", help="comma-separated overrides of the base point")
    run.add_argument("--tasks", default=",".join(SCRIPTED + LOCOMOTION))
    run.add_argument("--seeds", type=int, default=3, help="run seeds 100, 101, ...")
    run.add_argument("--algos", default="bc,dagger", help="comma-separated: of each variant's algorithms, these")
    run.add_argument("--root", type=Path, default=Path("multirun/defaults"))
    run.add_argument("--summaries", type=Path, default=ROOT / "docs" / "defaults")
    rep = sub.add_parser("report", help="tabulate the summaries")
    rep.add_argument("--summaries", type=Path, default=ROOT / "docs" / "defaults")
    rep.add_argument("--doc", type=Path, default=None, help="also write the table as a section of this page")
    acc = sub.add_parser("acceptance", help="run the defaults on the acceptance seeds and judge them")
    acc.add_argument("--checks", default=None, help="comma-separated: dagger, dagger_locomotion, bc, labels (default: all)")
    acc.add_argument("--root", type=Path, default=Path("multirun/acceptance"))
    acc.add_argument("--report-only", action="store_true", help="judge the finished runs; run nothing")
    acc.add_argument("--doc", type=Path, default=None, help="also write the verdicts as a section of this page")
    args = parser.parse_args()
    try:
        if args.command == "run":
            factors = tuple(args.factors.split(",")) if args.factors else None
            base = tuple(o for o in args.base.split(",") if o)
            levels = set(args.levels.split(",")) if args.levels else None
            for variant in (v for v in plan(factors) if levels is None or v.level in levels):
                print(f"{variant.name}: running", file=sys.stderr)
                run_variant(variant, tasks=tuple(args.tasks.split(",")), seeds=args.seeds, root=args.root.resolve(),
                            base=base, cwd=ROOT, algos=tuple(args.algos.split(",")))
                print(f"{variant.name}: {summarize_variant(variant, args.root.resolve(), args.summaries, base)}")
        elif args.command == "acceptance":
            sections = []
            kept = ROOT / "docs" / "defaults" / "acceptance"
            for check in check_names(args.checks):
                if not args.report_only:
                    run_check(check, args.root.resolve(), cwd=ROOT)
                summarize_check(check, args.root, kept)
                sections.append(acceptance_report(check, args.root, kept))
            text = "\n".join(sections)
            print(text)
            if args.doc:
                write_doc_section(args.doc, "acceptance", "## The defaults on the acceptance seeds\n\n" + text)
        else:
            summaries = sorted(args.summaries.glob("*.json"))
            if not summaries:
                raise FileNotFoundError(f"no summaries in {args.summaries}; run the sweep first")
            text = report(summaries)
            print(text)
            if args.doc:
                write_doc_section(args.doc, "defaults-sweep", "## Measured\n\n" + text)
    except (ValueError, OSError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
