"""Measure every registered task's expert (scripted or learned) and a random policy on seeds 0-9.

``python scripts/eval_experts.py --out docs/experts.md`` writes the table in the docs.
"""

import argparse
from pathlib import Path

from torchrl_il.analysis.experts import experts_page, experts_table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    table = experts_table(args.episodes)
    print(table, end="")
    if args.out is not None:
        args.out.write_text(experts_page(table))


if __name__ == "__main__":
    main()
