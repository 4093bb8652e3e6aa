"""Collect expert demonstrations into a dataset folder.

``python scripts/collect_demos.py env=reacher_easy episodes=25 out=datasets/reacher_easy``
"""

import hydra
from omegaconf import DictConfig

from torchrl_il.cli import collect_entry
from torchrl_il.config import register_collect_config

register_collect_config()


@hydra.main(version_base=None, config_path="../conf", config_name="collect")
def main(cfg: DictConfig) -> None:
    collect_entry(cfg)


if __name__ == "__main__":
    main()
