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
from collections import Counter
from pathlib import Path

from torchrl_il.io import atomic_write_json
from torchrl_il.testing.behaviour import (
    BehaviourError,
    classify,
    default_record_path,
    load_record,
    record_payload,
    run_cases,
    select_cases,
)

FAILING = ("DIFFERS", "missing", "failed")


def _record(args) -> int:
    cases = select_cases(args.only)
    kept = load_record(args.out) if args.only and args.out.is_file() else {}
    metrics, failed = dict(kept), 0
    for case, result, seconds in run_cases(cases, jobs=args.jobs, timeout=args.timeout):
        if isinstance(result, BehaviourError):
            failed += 1
            print(f"{case.name}: failed ({seconds:.1f} s): {result}", flush=True)
            continue
        metrics[case.name] = result
        print(f"{case.name}: recorded {len(result)} values ({seconds:.1f} s)", flush=True)
    if failed:
        print(f"{failed} of {len(cases)} cases failed; {args.out} left as it was")
        return 1
    atomic_write_json(record_payload(metrics), args.out)
    print(f"recorded {len(cases)} cases in {args.out}")
    return 0


def _compare(args) -> int:
    recorded = load_record(args.record)
    cases = select_cases(args.only)
    counts: Counter = Counter()
    for case, result, seconds in run_cases(cases, jobs=args.jobs, timeout=args.timeout):
        if isinstance(result, BehaviourError):
            counts["failed"] += 1
            print(f"{case.name}: failed ({seconds:.1f} s): {result}", flush=True)
            continue
        comparison = classify(case.name, recorded.get(case.name), result)
        counts[comparison.status] += 1
        print(f"{comparison.line(case.name)} ({seconds:.1f} s)", flush=True)
    order = ("same", "close", "expected difference", "DIFFERS", "missing", "failed")
    print(f"{len(cases)} cases: " + ", ".join(f"{counts[k]} {k}" for k in order))
    return 1 if any(counts[k] for k in FAILING) else 0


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
        status = _record(args) if args.command == "record" else _compare(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wall time {time.perf_counter() - start:.0f} s")
    return status


if __name__ == "__main__":
    sys.exit(main())
