"""The default experiment: BC and DAgger on ``cartpole_swingup``, side by side, with the defaults.

Runs ``scripts/train.py -m +experiment=demo`` (both algorithms on one budget of expert
labels and gradient steps, two jobs at once; a finished run is kept, so a second call only
reports), prints each run's final normalized return, disagreement rate and labels, and
writes a figure of normalized return against expert labels::

    python scripts/demo.py                      # multirun/demo, figure multirun/demo/demo.png
    python scripts/demo.py --png docs/demo.png --doc README.md   # the README's figure and table
"""

import argparse
import os
import subprocess
import sys
from pathlib import Path

from torchrl_il.evaluation.rounds import curves, plot_curves, read_results_with_config
from torchrl_il.io import write_doc_section

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ROOT / "multirun" / "demo"


def table(results: list[dict]) -> str:
    """One line per run: final normalized return (30 episodes), disagreement, labels, gradient steps."""
    lines = [f"{'algorithm':<10}{'normalized return':>19}{'disagreement':>14}{'expert labels':>15}"
             f"{'gradient steps':>16}"]
    for r in sorted(results, key=lambda r: r["algo"]):
        steps = r["rounds"][-1]["gradient_steps"]  # counted from the start of the run
        lines.append(f"{r['algo']:<10}{r['eval']['normalized_return']:>19.3f}{r['eval']['disagreement_rate']:>14.3f}"
                     f"{r['data']['expert_labels']:>15,}{steps:>16,}")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--png", type=Path, default=SWEEP / "demo.png", help="where the figure goes")
    parser.add_argument("--doc", type=Path, default=None, help="also write the table and the figure into this page")
    args = parser.parse_args()
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "train.py"), "-m", "+experiment=demo"], cwd=ROOT)
    if done.returncode != 0:
        print(f"error: the demo's runs failed (exit {done.returncode}); see {SWEEP}", file=sys.stderr)
        return done.returncode
    results = read_results_with_config(SWEEP)
    caption = (f"cartpole_swingup, seed 0, the defaults; final evaluation on {results[0]['eval']['episodes']} "
               "episodes")
    print()
    print(caption)
    print(table(results))
    args.png.parent.mkdir(parents=True, exist_ok=True)
    path = plot_curves(curves(results), args.png)
    print(f"normalized return against expert labels: {path}")
    if args.doc is not None:
        figure = os.path.relpath(path, args.doc.parent)
        write_doc_section(args.doc, "demo", "\n".join(
            ["```", "$ make demo", caption, table(results), "```", "",
             f"![normalized return against expert labels, BC and DAgger]({figure})"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
