"""The non-Markovian study: ``python scripts/nonmarkov.py memory|history|copycat|chunks MULTIRUN_DIR``.

``memory``: success on ``point_mass_cue`` by backbone; ``history``: validation error
and return against the history length k, beside the recurrent backbones; ``copycat``:
return with and without the previous-action nuisance, and what each mitigation
recovers; ``chunks``: validation error and return against the chunk length k, beside the
history study's backbones (``--history``) (:mod:`torchrl_il.analysis.nonmarkov`). With ``--doc`` each writes its
section of the results page (printed otherwise); with ``--png`` its figure.
"""

import argparse
import sys
from pathlib import Path

from torchrl_il.analysis.nonmarkov import DOC_SECTIONS, SECTIONS
from torchrl_il.io import write_doc_section
from torchrl_il.run_dir import NoRunsSelectedError
from torchrl_il.sweeps import read_sweep


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=tuple(SECTIONS))
    parser.add_argument("multirun_dir")
    parser.add_argument("--doc", help="results page to write the section into")
    parser.add_argument("--png", help="where to write the figure")
    parser.add_argument("--history", help="chunks: the history study's multirun, shown beside the chunks")
    args = parser.parse_args(argv)
    if not Path(args.multirun_dir).is_dir():
        print(f"error: {args.multirun_dir} is not a directory", file=sys.stderr)
        return 2
    try:
        missing = read_sweep(args.multirun_dir).missing_line()
        if missing:
            print(missing, file=sys.stderr)
        if args.history is not None and args.study != "chunks":
            parser.error("--history is read by the chunks study only")
        extra = {"history": args.history} if args.history is not None else {}
        body = SECTIONS[args.study](args.multirun_dir, doc=args.doc, png=args.png, **extra)
    except NoRunsSelectedError as err:
        raise SystemExit(f"error: {err}") from None
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.doc:
        write_doc_section(args.doc, DOC_SECTIONS[args.study], body)
    else:
        print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
