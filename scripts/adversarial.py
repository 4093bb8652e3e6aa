"""BC, DAgger and GAIL from 10 demonstrations: ``python scripts/adversarial.py MULTIRUN_DIR ...``.

Reads the ``results.json`` of the runs below the given directories (the sweeps of
``+experiment=adversarial``, ``adversarial_bc``, ``adversarial_dagger``,
``adversarial_bcinit``), prints the table of final normalized return with the expert
labels and environment steps each algorithm used (:mod:`torchrl_il.analysis.adversarial`).
With ``--doc`` it writes its section of the results page, with ``--png`` the figure;
``--carry`` keeps the rows of the page's section whose algorithm and task have no
runs here, in a table of their own (a regeneration that reruns some sweeps only).
"""

import argparse
import sys
from pathlib import Path

from torchrl_il.analysis.adversarial import (
    adversarial_section,
    carried_rows,
    comparison_rows,
    comparison_table,
    comparison_verdicts,
    load_comparison,
    plot_comparison,
)
from torchrl_il.io import read_doc_section, write_doc_section


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path)
    parser.add_argument("--doc", type=Path, default=None)
    parser.add_argument("--png", type=Path, default=None)
    parser.add_argument("--carry", action="store_true",
                        help="keep the --doc section's rows of the algorithms and tasks without runs here")
    args = parser.parse_args()
    try:
        results, missing = load_comparison(args.dirs)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    for line in missing:
        print(line, file=sys.stderr)
    rows = comparison_rows(results)
    print(comparison_table(rows) + "\n".join(comparison_verdicts(rows)))
    if args.png is not None:
        plot_comparison(results, rows, args.png)
    if args.doc is not None:
        carried = []
        if args.carry and args.doc.exists():
            carried = carried_rows(read_doc_section(args.doc, "adversarial"), rows)
        write_doc_section(args.doc, "adversarial", adversarial_section(results, png=args.png, carried=carried,
                                                                         dirs=args.dirs, doc=args.doc, carry=args.carry))


if __name__ == "__main__":
    main()
