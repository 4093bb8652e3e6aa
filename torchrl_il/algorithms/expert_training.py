"""Training a learned expert: SAC on a task, then the export that the expert registry loads.

:func:`train_expert` is what ``scripts/train_expert.py`` runs: it trains (or resumes) a
:class:`~torchrl_il.trainers.SoftActorCritic` in ``run_dir``, keeps the actor of the best
evaluation during training (on seeds away from the final ones), evaluates it on seeds
``0 .. final_episodes - 1``, records the returns of a few short episodes for the tests to
replay, and exports the deterministic actor with
:func:`~torchrl_il.experts.learned.save_learned_expert`.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

import torchrl_il
from torchrl_il.envs import action_bounds, get_task
from torchrl_il.evaluation import evaluate
from torchrl_il.experts.learned import LearnedExpert, save_learned_expert, save_learned_metadata
from torchrl_il.io import atomic_write_json
from torchrl_il.loggers import make_logger
from torchrl_il.trainers import SACSettings, SoftActorCritic

__all__ = ["short_horizon_returns", "train_expert"]

log = logging.getLogger(__name__)


def short_horizon_returns(policy, task: str, *, steps: int, episodes: int) -> list[float]:
    """Returns of ``episodes`` episodes cut at ``steps`` steps, on task seeds ``0 .. episodes - 1``."""
    result = evaluate(policy, task=task, episodes=episodes, seed=0, max_steps=steps)
    return [float(r) for r in result.returns]


def _export_metadata(cfg: DictConfig, trainer, settings, sac: dict) -> dict:
    """What an exported expert records of its task, network and training (its evaluation comes after)."""
    task = cfg.env.name
    spec = get_task(task)
    low, high = (bound.tolist() for bound in action_bounds(trainer.action_spec))
    best = max(trainer.history, key=lambda h: h["return_mean"])
    return {
        "task": task,
        "action_repeat": spec.action_repeat,
        "obs_dim": trainer.obs_dim,
        "action_dim": len(low),
        "action_low": low,
        "action_high": high,
        "num_cells": list(settings.num_cells),
        "algorithm": "sac",
        "seed": int(cfg.seed),
        "training": {
            "steps": trainer.steps,
            "control_steps": trainer.steps * spec.action_repeat,
            "updates": trainer.updates,
            "train_s": round(trainer.train_s, 1),
            "threads": int(cfg.threads),
            "selected_step": best["step"],
            "selected_return": best["return_mean"],
            "selected_on_seeds": [settings.eval_seed, settings.eval_seed + settings.eval_episodes - 1],
            "settings": sac,
        },
        "library_version": torchrl_il.__version__,
        "torch_version": torch.__version__,
    }


def _evaluate_export(cfg: DictConfig, out: Path, action_spec, metadata: dict):
    """The exported expert, loaded as the registry loads it, on the final seeds and the tests' short episodes."""
    task = cfg.env.name
    probe_expert = LearnedExpert(action_spec, task=task, path=out, action_key="action")
    final = evaluate(probe_expert, task=task, episodes=cfg.final_episodes, seed=0)
    metadata["evaluation"] = {
        "episodes": cfg.final_episodes,
        "seeds": [0, cfg.final_episodes - 1],
        "return_mean": final.return_mean,
        "return_std": final.return_std,
        "returns": [float(r) for r in final.returns],
    }
    metadata["check"] = {
        "steps": cfg.check_steps,
        "seeds": [0, cfg.check_episodes - 1],
        "returns": short_horizon_returns(probe_expert, task, steps=cfg.check_steps, episodes=cfg.check_episodes),
    }
    return final


def train_expert(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Trains a SAC expert as ``cfg`` says and exports it; returns the export's metadata.

    Args:
        cfg: a :class:`~torchrl_il.config.TrainExpertConfig`.
        run_dir: the run directory: checkpoints, logs and (by default) the export.
    """
    task = cfg.env.name
    run_dir = Path(run_dir)
    out = Path(cfg.out) if cfg.out else run_dir / "expert" / f"{task}.pt"
    if out.suffix != ".pt":
        raise ValueError(f"out must name a .pt file, got {out}")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    sac = OmegaConf.to_container(cfg.sac, resolve=True)
    settings = SACSettings(**sac)
    run_dir.mkdir(parents=True, exist_ok=True)
    logger = make_logger(cfg.logger.kind, log_dir=run_dir, exp_name=f"{task}-sac-s{cfg.seed}",
                         project=cfg.logger.project, group=run_dir.name, tags=(task, "sac", "expert"),
                         config=OmegaConf.to_container(cfg, resolve=True), mode=cfg.logger.mode)
    with logger:
        trainer = SoftActorCritic(task, settings, run_dir, logger, seed=cfg.seed)
        if cfg.resume:
            trainer.load()
            log.info("resumed %s at step %d", task, trainer.steps)
        summary = trainer.train()
        trainer.save()
        if trainer.best_actor_state is None or (
            trainer.history and trainer.history[-1]["step"] != trainer.steps
        ):
            trainer.evaluate()
        atomic_write_json(summary | {"history": trainer.history}, run_dir / "training_log.json")
        trainer.actor_net.load_state_dict(trainer.best_actor_state)
        metadata = _export_metadata(cfg, trainer, settings, sac)
        # Write the weights first, then evaluate them as the registry will load them.
        save_learned_expert(trainer.actor_net, out, metadata)
        start = time.perf_counter()
        final = _evaluate_export(cfg, out, trainer.action_spec, metadata)
        save_learned_metadata(out, metadata)
        logger.log({"eval/final_return_mean": final.return_mean}, step=trainer.steps)
        shown = os.path.relpath(out) if out.resolve().is_relative_to(Path.cwd()) else out
        log.info("exported %s: return %.1f +- %.1f over %d episodes (%.0f s of training, %.0f s to evaluate)",
                 shown, final.return_mean, final.return_std, cfg.final_episodes, trainer.train_s,
                 time.perf_counter() - start)
    return metadata
