"""The shipped learned experts: their training budget, returns and training curves.

``python scripts/learned_experts.py --doc docs/learned_experts.md --png docs/learned_experts.png``

Reads each shipped expert's metadata (``torchrl_il/experts/weights/<task>.json``) and its
committed training log (``docs/training_logs/<task>/training_log.json``), re-evaluates the
shipped weights on task seeds 0-9 as the registry loads them, and writes a table and a
figure of the evaluation return against agent steps during training.
"""

import argparse
from pathlib import Path

from torchrl_il.analysis.experts import learned_experts_section, learned_experts_table, plot_training_curves
from torchrl_il.io import write_doc_section

LOGS = Path(__file__).resolve().parents[1] / "docs" / "training_logs"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--doc", type=Path, default=None)
    parser.add_argument("--png", type=Path, default=None)
    args = parser.parse_args()
    table, curves = learned_experts_table(args.episodes, logs=LOGS)
    print(table, end="")
    if args.doc is not None:
        write_doc_section(args.doc, "learned-experts", learned_experts_section(table, with_figure=bool(curves)))
    if args.png is not None and curves:
        plot_training_curves(curves, args.png)


if __name__ == "__main__":
    main()
