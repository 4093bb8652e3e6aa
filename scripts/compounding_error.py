"""The compounding-error analysis: ``python scripts/compounding_error.py chain|dmcontrol``.

``chain`` (the default): the chain MDP, simulated and with the library's own learners
(:func:`torchrl_il.analysis.chain.chain_section`); ``dmcontrol MULTIRUN_DIR``: BC and
DAgger round policies at matched held-out ``eps``
(:func:`torchrl_il.analysis.checkpoints.dmcontrol_section`). Each writes a figure and,
with ``--doc``, a section of the results page.
"""

import argparse
import sys
from pathlib import Path

from torchrl_il.analysis import load_checkpoints
from torchrl_il.analysis.chain import chain_section
from torchrl_il.analysis.checkpoints import dmcontrol_section
from torchrl_il.io import write_doc_section
from torchrl_il.sweeps import read_sweep


def chain(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="compounding_error.py chain", description="the chain MDP check")
    parser.add_argument("--eps", type=float, default=0.002)
    parser.add_argument("--q", type=float, default=0.5)
    parser.add_argument("--rollouts", type=int, default=10_000)
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps per fit of the library learners")
    parser.add_argument("--png", type=Path, default=Path("docs/compounding_chain.png"))
    parser.add_argument("--doc", type=Path, default=None)
    args = parser.parse_args(argv)
    text = chain_section(**vars(args))
    if args.doc is not None:
        write_doc_section(args.doc, "compounding-chain", text)
    print(text)


def dmcontrol(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="compounding_error.py dmcontrol", description="the dm-control study")
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=20, help="rollouts per matched checkpoint")
    parser.add_argument("--held-out", type=int, default=10, dest="held_out_episodes", metavar="HELD_OUT",
                        help="held-out expert episodes for eps (half of them are the drift reference)")
    parser.add_argument("--within", type=float, default=0.2, help="largest relative eps gap of a pair")
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--png", type=Path, default=Path("docs/compounding_dmcontrol.png"))
    parser.add_argument("--doc", type=Path, default=None)
    args = parser.parse_args(argv)
    missing = read_sweep(args.multirun_dir).missing_line()
    checkpoints = load_checkpoints(args.multirun_dir)
    if missing:
        print(missing, file=sys.stderr)
    text = dmcontrol_section(checkpoints, **vars(args))
    if args.doc is not None:
        write_doc_section(args.doc, "compounding-dmcontrol", text)
    print(text)


def main() -> None:
    argv = sys.argv[1:]
    command = argv.pop(0) if argv and argv[0] in ("chain", "dmcontrol") else "chain"
    try:
        (chain if command == "chain" else dmcontrol)(argv)
    except (ValueError, FileNotFoundError) as err:  # a refused checkpoint or run folder: one line
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
