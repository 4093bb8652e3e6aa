"""Which figures of a regenerated results page moved, and which verdicts changed.

    git show HEAD~5:docs/results.md > /tmp/before.md
    python scripts/results_moved.py /tmp/before.md docs/results.md               # print
    python scripts/results_moved.py /tmp/before.md docs/results.md --doc docs/results.md   # its "moved" section
"""

import argparse
import sys
from pathlib import Path

from torchrl_il.analysis.moved import moved_report
from torchrl_il.io import write_doc_section


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path, help="the page before the regeneration")
    parser.add_argument("after", type=Path, help="the regenerated page")
    parser.add_argument("--threshold", type=float, default=0.05, help="the least change reported (fractions)")
    parser.add_argument("--doc", type=Path, default=None, help="write the report as this page's 'moved' section")
    args = parser.parse_args()
    for path in (args.before, args.after):
        if not path.is_file():
            print(f"error: {path} is not a file", file=sys.stderr)
            return 2
    text = moved_report(args.before.read_text(), args.after.read_text(), args.threshold)
    if args.doc is not None:
        write_doc_section(args.doc, "moved", "## What moved in the regeneration\n\n" + text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
