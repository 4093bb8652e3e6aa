"""Train a SAC expert on a task and export it: ``python scripts/train_expert.py env=walker_walk``.

The export (``<run_dir>/expert/<task>.pt`` and its ``.json``, or ``out=``) is what
``expert=learned expert.path=<file.pt>`` loads; copy it to ``torchrl_il/experts/weights/``
to ship it. ``run_dir=<dir> resume=true`` continues an interrupted run from its checkpoint.
"""

import hydra
from omegaconf import DictConfig

from torchrl_il.cli import train_expert_entry
from torchrl_il.config import register_train_expert_config

register_train_expert_config()


@hydra.main(version_base=None, config_path="../conf", config_name="train_expert")
def main(cfg: DictConfig) -> None:
    train_expert_entry(cfg)


if __name__ == "__main__":
    main()
