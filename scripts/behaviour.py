"""Record the metrics of a fixed set of tiny runs, or compare this tree against the record.

``python scripts/behaviour.py record --jobs 2`` runs every case of
``torchrl_il.testing.behaviour`` and writes ``tests/behaviour/recorded.json`` (with
``--only``, only the matching cases are rerun and replaced in the record).
``python scripts/behaviour.py compare --jobs 2`` reruns them and prints one line per case:
``same`` (bit-identical), ``close`` (within round-off), ``expected difference`` (listed in
``EXPECTED``), ``DIFFERS`` (with the first differing keys) or ``missing``, then a summary.
The exit status is 1 when a case differs, is missing from the record or fails to run.
"""

import argparse
import sys
import time
from pathlib import Path

from torchrl_il.testing.behaviour import compare, default_record_path, record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("record", "compare"):
        p = sub.add_parser(name)
        p.add_argument("--jobs", type=int, default=1, help="cases run at once (default 1)")
        p.add_argument("--only", default=None, help="only the cases whose name contains this text")
        p.add_argument("--timeout", type=float, default=600.0, help="seconds allowed to each subprocess")
    sub.choices["record"].add_argument("--out", type=Path, default=default_record_path(),
                                       help="the record to write (default tests/behaviour/recorded.json)")
    sub.choices["compare"].add_argument("--record", type=Path, default=default_record_path(),
                                        help="the record to compare against")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    start = time.perf_counter()
    try:
        status = (record(only=args.only, out=args.out, jobs=args.jobs, timeout=args.timeout) if args.command == "record"
                  else compare(only=args.only, record_path=args.record, jobs=args.jobs, timeout=args.timeout))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wall time {time.perf_counter() - start:.0f} s")
    return status


if __name__ == "__main__":
    sys.exit(main())
