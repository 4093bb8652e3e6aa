"""What moved between two versions of a results page: the figures of its tables and its verdicts.

A regenerated page (``docs/results.md``) is compared with the version before it, section by
section (the ``<!-- name -->`` markers the generators write), so that the page can say which
figures moved, by how much, and which claims changed::

    python scripts/results_moved.py OLD.md docs/results.md --doc docs/results.md

Each table row is keyed by its text cells (task, algorithm, policy...), each figure by its
row and its column header; a cell's figure is its first number (``0.742 ± 0.101`` reads
0.742, ``62% ± 9`` reads 62). A verdict is a list item that ends in ``yes`` or ``no`` (or
holds ``pass`` / ``FAIL``), keyed by its text with the numbers taken out.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["Move", "VerdictChange", "moved_report", "read_sections", "compare"]

_SECTION = re.compile(r"<!-- ([\w-]+) -->\n(.*?)<!-- /\1 -->", re.S)
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")
_VERDICT = re.compile(r"\b(yes|no|pass|FAIL)\b")


@dataclass(frozen=True)
class Move:
    """One figure of a table that changed by at least the threshold."""

    section: str
    row: str
    column: str
    old: float
    new: float

    @property
    def delta(self) -> float:
        return self.new - self.old


@dataclass(frozen=True)
class VerdictChange:
    """A claim whose verdict changed (or that appeared or went away: ``None``)."""

    section: str
    claim: str
    old: str | None
    new: str | None


def read_sections(text: str) -> dict[str, str]:
    """The page's generated sections by name."""
    return {m.group(1): m.group(2) for m in _SECTION.finditer(text)}


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


_FIGURE = re.compile(r"-?\d[\d,]*(?:\.\d+)?%?(?:\s*±\s*\d+(?:\.\d+)?%?)?")


def _is_figure(cell: str) -> bool:
    """A number, maybe a percentage, maybe with ``± half-width``, an interval or a count in brackets."""
    bare = re.sub(r"\s*[\[(][^\])]*[\])]", "", cell).strip()
    return bool(_FIGURE.fullmatch(bare))


def _tables(section: str) -> dict[tuple[str, str], tuple[float, bool]]:
    """Figures of every table in a section, keyed by (row key, column header): the number
    and whether it is a percentage."""
    figures: dict[tuple[str, str], tuple[float, bool]] = {}
    lines = section.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("|") and i + 1 < len(lines) and re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", lines[i + 1].strip()):
            header = _cells(lines[i])
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                cells = _cells(lines[i])
                first = next((j for j, c in enumerate(cells) if _is_figure(c)), len(cells))
                key = " / ".join(c for c in cells[:first] if c)
                for column, cell in zip(header, cells):
                    if _is_figure(cell):
                        figures[(key, column)] = (float(_NUMBER.search(cell.replace(",", "")).group()), "%" in cell)
                i += 1
        else:
            i += 1
    return figures


def _verdicts(section: str) -> dict[str, str]:
    out = {}
    for line in section.splitlines():
        if line.startswith("- "):
            found = _VERDICT.findall(line)
            if found:
                out[_NUMBER.sub("#", _VERDICT.sub("", line[2:])).strip().rstrip(" .:;")] = found[-1]
    return out


def compare(old: str, new: str, threshold: float = 0.05,
            percent_threshold: float = 5.0) -> tuple[list[Move], list[VerdictChange], list[str]]:
    """The figures that moved by at least ``threshold`` (``percent_threshold`` for a column
    of percentages), the verdicts that changed, and the sections in one page only."""
    # The report's own section is not a result.
    before, after = ({k: v for k, v in read_sections(page).items() if k != "moved"} for page in (old, new))
    moves: list[Move] = []
    changes: list[VerdictChange] = []
    for name in (n for n in after if n in before):
        old_fig, new_fig = _tables(before[name]), _tables(after[name])
        for key in (k for k in new_fig if k in old_fig):
            (was, _), (now, percent) = old_fig[key], new_fig[key]
            if abs(now - was) >= (percent_threshold if percent else threshold):
                moves.append(Move(name, key[0], key[1], was, now))
        old_v, new_v = _verdicts(before[name]), _verdicts(after[name])
        for claim in sorted(set(old_v) | set(new_v)):
            if old_v.get(claim) != new_v.get(claim):
                changes.append(VerdictChange(name, claim, old_v.get(claim), new_v.get(claim)))
    only = [f"{n} (new)" for n in after if n not in before] + [f"{n} (gone)" for n in before if n not in after]
    return moves, changes, only


def moved_report(old: str, new: str, threshold: float = 0.05, percent_threshold: float = 5.0) -> str:
    """Markdown: the moves as one table per section, then the verdicts that changed."""
    moves, changes, only = compare(old, new, threshold, percent_threshold)
    lines = [f"Figures that moved by at least {threshold} (at least {percent_threshold:g} points in a "
             "column of percentages), and verdicts that changed, against the page before the regeneration."]
    sections = list(dict.fromkeys(m.section for m in moves))
    for name in sections:
        lines += ["", f"**{name}**", "", "| row | column | before | now | change |", "|---|---|---|---|---|"]
        lines += [f"| {m.row} | {m.column} | {m.old:g} | {m.new:g} | {m.delta:+.3g} |" for m in moves if m.section == name]
    if not moves:
        lines += ["", "No figure moved by that much."]
    if changes:
        lines += ["", "Verdicts that changed:", ""]
        lines += [f"- {c.section}: {c.claim}: {c.old or 'absent'} -> {c.new or 'absent'}" for c in changes]
    if only:
        lines += ["", "Sections in one version only: " + ", ".join(only) + "."]
    return "\n".join(lines) + "\n"
