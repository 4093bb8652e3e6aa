"""Train a policy from a Hydra config: ``python scripts/train.py env=reacher_easy data.num_demos=5``."""

import hydra
from omegaconf import DictConfig

from torchrl_il.cli import hydra_entry, register_configs

register_configs()


@hydra.main(version_base=None, config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(cfg)


if __name__ == "__main__":
    main()
