"""Run every bad input against the real entry points: ``python scripts/reliability.py --doc docs/reliability.md``.

Each case of ``torchrl_il.testing.bad_inputs`` runs in a fresh temporary folder;
the script prints one line per case as it ends, then the figures. ``--doc`` writes
the page (figures, then one table per group); ``--cheap`` runs only the cases
refused before any work; ``--jobs`` runs that many at once. The exit status is 1
when a case did not end as it should.
"""

import argparse
import shlex
import sys
from pathlib import Path

from torchrl_il.testing.bad_inputs import CASES, FIGURES, cheap_cases, render_markdown, run_cases, summarize


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--doc", type=Path, help="write the page here (docs/reliability.md)")
    parser.add_argument("--cheap", action="store_true", help="only the cases refused before any work")
    parser.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    parser.add_argument("--only", default="", help="only the cases whose name contains this text")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    cases = cheap_cases() if args.cheap else list(CASES)
    cases = [c for c in cases if args.only.lower() in c.id.lower()]

    def show(result):
        mark = "ok " if result.ok else "BAD"
        print(f"{mark} {result.outcome:<12} {result.seconds:5.1f}s  {result.case.id}: {result.message}", flush=True)

    results = run_cases(cases, jobs=args.jobs, on_result=show)
    counts = summarize(results)
    print()
    for key, label in FIGURES:
        print(f"{counts[key]:4d}  {label}")
    print(f"{counts['as_expected']:4d}  of {counts['tried']} ended as they should")
    if args.doc is not None:
        command = " ".join(["python scripts/reliability.py", *(shlex.quote(a) for a in (argv or sys.argv[1:]))])
        args.doc.parent.mkdir(parents=True, exist_ok=True)
        args.doc.write_text(render_markdown(results, command=command))
        print(f"wrote {args.doc}")
    return 0 if counts["as_expected"] == counts["tried"] else 1


if __name__ == "__main__":
    sys.exit(main())
