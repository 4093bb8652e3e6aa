"""What the scripts share: turning a Hydra job into a run, and errors into one line."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from torchrl_il.config import register_configs

__all__ = ["collect_entry", "fail", "hydra_entry", "register_configs", "train_expert_entry"]

log = logging.getLogger("torchrl_il")


def fail(message: str) -> None:
    """Prints ``error: message`` on stderr and exits with status 2."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def hydra_entry(cfg: DictConfig) -> dict:
    """Runs the experiment of a Hydra job in its run directory.

    Runs of one multirun share a wandb group named after the sweep directory.
    Errors the library raises for bad input (``ValueError``, ``FileNotFoundError``)
    end the process with one line and status 2.
    """
    from torchrl_il.experiment import run

    # TorchRL announces every storage it allocates at INFO; a run in rounds makes many.
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    hc = HydraConfig.get()
    output_dir = Path(hc.runtime.output_dir)
    if hc.mode == RunMode.MULTIRUN:
        group = Path(hc.sweep.dir).name
        group = f"{Path(hc.sweep.dir).parent.name}_{group}"
    else:
        group = output_dir.name
    try:
        return run(cfg, output_dir, group=group)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        fail(str(err))


def collect_entry(cfg: DictConfig) -> None:
    """Collects ``cfg.episodes`` expert episodes and writes the dataset folder ``cfg.out``."""
    from torchrl_il.data import collect_demonstrations, save_demonstrations
    from torchrl_il.envs import get_task, make_env
    from torchrl_il.experts import expert_options, make_expert

    try:
        if cfg.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {cfg.episodes}")
        if Path(cfg.out).exists():
            raise FileExistsError(f"{cfg.out} already exists; remove it or choose another out=")
        get_task(cfg.env.name)
        env = make_env(cfg.env.name)
        expert = make_expert(cfg.env.name, cfg.expert.kind, action_spec=env.action_spec,
                             **expert_options(cfg.expert, seed=cfg.seed))
        env.close()
        dataset = collect_demonstrations(
            cfg.env.name, expert, cfg.episodes, seed=cfg.seed,
            num_envs=cfg.env.num_envs, expert_name=cfg.expert.kind,
        )
        path = save_demonstrations(dataset, cfg.out)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        fail(str(err))
    log.info(
        "wrote %s: %d episodes, %d transitions, expert return %.1f",
        path, dataset.num_episodes, len(dataset), dataset.metadata["return_mean"],
    )


def train_expert_entry(cfg: DictConfig) -> None:
    """Trains and exports a SAC expert in ``cfg.run_dir`` (Hydra's run directory by default)."""
    from torchrl_il.experts.training import train_expert

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    try:
        train_expert(cfg, cfg.run_dir)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        fail(str(err))
