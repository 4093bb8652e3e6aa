"""Export a project dataset as a Minari or LeRobot v3 dataset.

``python scripts/export_dataset.py datasets/cartpole_balance --format minari --out datasets/minari/cartpole_balance-expert-v0``

SRC is a demonstrations folder (``scripts/collect_demos.py``) or an interactive run's
folder (its aggregated rounds). A Minari ``--out`` is ``<root>/<name>-v<version>``;
``data.path=`` reads either export back (docs/datasets.md).
"""

import argparse
import logging


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", help="a demonstrations folder or an interactive run folder")
    parser.add_argument("--format", required=True, choices=("minari", "lerobot"), help="the format written")
    parser.add_argument("--out", required=True, help="the dataset folder to create")
    args = parser.parse_args()
    # The library's own lines only: the simulator's start-up lines are not the user's concern.
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(message)s"))
    log = logging.getLogger("torchrl_il")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False  # absl's root handler, which dm-control installs, would print it again
    from torchrl_il.cli import export_entry

    export_entry(args.src, args.format, args.out)


if __name__ == "__main__":
    main()
