"""How much of the package is duplicated: pylint's duplicate-code messages (R0801), counted.

Runs ``pylint --disable=all --enable=duplicate-code --min-similarity-lines=6 torchrl_il``
(pylint's defaults leave out comments, docstrings, imports and signatures) and prints
one line per message, then the figure: the number of messages and the duplicated lines
they cover. A message names a block of lines found in two or more files; its
duplicated lines are the block's length, counted once per message ("lines"), and the
lines its ranges span in all the files it names ("source lines").

Usage:
    python benchmarks/duplicate_code.py
    python benchmarks/duplicate_code.py --min-lines 4 torchrl_il/policies
"""

import argparse
import json
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_RANGE = re.compile(r"^==(?P<module>[\w.]+):\[(?P<start>\d+):(?P<end>\d+)\]$")


@dataclass(frozen=True)
class Duplicate:
    """One R0801 message: the ranges it names and the length of the shared block."""

    ranges: tuple[tuple[str, int, int], ...]
    lines: int

    @property
    def source_lines(self) -> int:
        return sum(end - start for _, start, end in self.ranges)


def parse_message(text: str) -> Duplicate:
    """Reads one duplicate-code message.

    Args:
        text: the message as pylint's JSON output holds it: a first line, one
            ``==module:[start:end]`` line per file, then the shared lines.

    Returns:
        The message's ranges and the number of shared lines.

    Example:
        >>> text = "Similar lines in 2 files\\n==a.b:[3:6]\\n==a.c:[10:14]\\n    x = 1\\n    y = 2\\n    z = 3"
        >>> d = parse_message(text)
        >>> d.lines, d.source_lines
        (3, 7)
    """
    ranges, shared = [], 0
    for line in text.splitlines()[1:]:
        match = _RANGE.match(line.strip())
        if match:
            ranges.append((match["module"], int(match["start"]), int(match["end"])))
        elif line.strip():
            shared += 1
    if not ranges:
        raise ValueError(f"not a duplicate-code message: {text[:80]!r}")
    return Duplicate(tuple(ranges), shared)


def run_pylint(paths: list[str], min_lines: int) -> list[Duplicate]:
    """Runs pylint's duplicate-code check on ``paths`` from the repository root."""
    cmd = [sys.executable, "-m", "pylint", "--disable=all", "--enable=duplicate-code",
           f"--min-similarity-lines={min_lines}", "--output-format=json2", "--score=n", *paths]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    # pylint's exit status is a bit field of the message kinds it found; 1 and 32 are its own failures.
    if proc.returncode & (1 | 32) or not proc.stdout.strip():
        raise SystemExit(f"pylint failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    messages = json.loads(proc.stdout)["messages"]
    return [parse_message(m["message"]) for m in messages if m["messageId"] == "R0801"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("paths", nargs="*", default=["torchrl_il"], help="packages or files to check")
    parser.add_argument("--min-lines", type=int, default=6, help="pylint's --min-similarity-lines")
    args = parser.parse_args()
    duplicates = run_pylint(args.paths, args.min_lines)
    for d in sorted(duplicates, key=lambda d: -d.lines):
        where = ", ".join(f"{module}:[{start}:{end}]" for module, start, end in d.ranges)
        print(f"{d.lines:4d} lines  {where}")
    print(f"pylint --disable=all --enable=duplicate-code --min-similarity-lines={args.min_lines} "
          f"{' '.join(args.paths)}")
    print(f"duplicate-code messages (R0801): {len(duplicates)}; duplicated lines: "
          f"{sum(d.lines for d in duplicates)}; source lines in their ranges: "
          f"{sum(d.source_lines for d in duplicates)}")


if __name__ == "__main__":
    main()
