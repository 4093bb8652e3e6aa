"""``algo=bc``: behavioral cloning from a fixed set of expert demonstrations."""

from __future__ import annotations

import logging
import time

from omegaconf import OmegaConf

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import run_interactive
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.collectors import ExpertDemonstrations, collect_demonstrations
from torchrl_il.data import DemoDataset, load_demonstrations, split_by_episode
from torchrl_il.data.minari_format import minari_dataset_path
from torchrl_il.instantiate import ConfigError
from torchrl_il.objectives import build_learner
from torchrl_il.run_dir import CHECKPOINT_FILE
from torchrl_il.runs import check_identity, resumable_checkpoint, run_identity
from torchrl_il.trainers import (
    BCTrainer,
    load_checkpoint,
    make_replay_buffer,
    on_host,
    resolve_device,
    resolve_lr_schedule,
)

__all__ = ["run_bc", "get_demonstrations"]

log = logging.getLogger(__name__)


def get_demonstrations(ctx: RunContext) -> DemoDataset:
    """Loads ``data.path`` or the local Minari dataset ``data.id``, or collects the demonstrations.

    A loaded dataset may be in any format :func:`~torchrl_il.data.load_demonstrations`
    reads (``data.format``), checked against the task.

    ``data.num_demos`` training episodes plus ``data.val_episodes`` held-out ones.
    """
    cfg = ctx.cfg
    wanted = cfg.data.num_demos + cfg.data.val_episodes
    path = cfg.data.path or (minari_dataset_path(cfg.data.id) if cfg.data.get("id") else None)
    if path:
        dataset = load_demonstrations(path, task=cfg.env.name, env=ctx.env, format=cfg.data.get("format", "auto"))
        if dataset.num_episodes < wanted:
            raise ValueError(
                f"dataset {path} has {dataset.num_episodes} episodes, the run needs "
                f"{wanted} (data.num_demos={cfg.data.num_demos} + data.val_episodes={cfg.data.val_episodes})"
            )
        if dataset.num_episodes > wanted:
            data = dataset.data[dataset.data.get(keys.EPISODE) < wanted]
            dataset = DemoDataset(data, {**dataset.metadata, "episodes": wanted})
        return dataset
    # Demonstration seeds are apart from the evaluation seeds and differ per run seed.
    return collect_demonstrations(
        cfg.env.name,
        ctx.expert,
        wanted,
        seed=cfg.data.seed + 1000 * cfg.seed,
        num_envs=cfg.env.num_envs,
        expert_name=cfg.expert.kind,
    )


def run_bc(ctx: RunContext) -> AlgorithmResult:
    """Collects or loads demonstrations, trains the policy by BC, and evaluates it.

    With ``algo.rounds > 0`` the expert's demonstrations come round by round, on
    the same label and gradient-step budget as the interactive algorithms.

    A run asked to stop (SIGTERM, SIGUSR1) writes ``checkpoint.pt`` after its current
    gradient step and stops (:class:`~torchrl_il.runs.RunStopped`); started again in the
    same folder it collects the same demonstrations and trains on from that checkpoint
    (its weights, optimizer, step and minibatch generator).
    """
    cfg = ctx.cfg
    if cfg.algo.rounds > 0:
        return run_interactive(ctx, ExpertDemonstrations())
    checkpoint = ctx.output_dir / CHECKPOINT_FILE
    resuming = resumable_checkpoint(ctx.output_dir) is not None
    check_identity(ctx.output_dir, run_identity(cfg), resuming=resuming, holds="the checkpoint")
    start = time.perf_counter()
    dataset = get_demonstrations(ctx)
    train_data, val_data = split_by_episode(dataset, cfg.data.val_episodes)
    if cfg.train.batch_size > train_data.shape[0]:
        raise ConfigError(
            f"train.batch_size={cfg.train.batch_size} is above the {train_data.shape[0]} training transitions "
            f"of the {cfg.data.num_demos} demonstrations (data.num_demos); use train.batch_size of at most "
            f"{train_data.shape[0]} or more demonstrations"
        )
    collect_s = time.perf_counter() - start
    policy, loss = build_learner(cfg, ctx.env.observation_spec[keys.OBSERVATION], ctx.env.action_spec)
    trainer = BCTrainer(
        loss,
        make_replay_buffer(train_data, loss, batch_size=cfg.train.batch_size),
        val_data=val_data,
        lr=cfg.train.lr,
        val_every=cfg.train.val_every,
        eval_every=cfg.train.eval_every,
        eval_fn=lambda: {f"eval/{k}": v for k, v in ctx.evaluate(on_host(policy)).items() if v is not None},
        logger=ctx.logger,
        checkpoint_path=ctx.output_dir / "checkpoint.pt",
        compile=cfg.train.compile,
        matmul_precision=cfg.train.matmul_precision,
        grad_clip=cfg.train.grad_clip,
        lr_schedule=resolve_lr_schedule(cfg.train.lr_schedule, rounds=False),
        lr_final=cfg.train.lr_final,
        progress=cfg.train.progress,
        stop_on_request=True,
        device=resolve_device(OmegaConf.select(cfg, "train.device", default="auto")),
    )
    if resuming:
        state, _ = load_checkpoint(checkpoint, what="BC checkpoint")
        trainer.load_state_dict(state, rng=True)
        log.info("resuming bc at gradient step %d of %d", trainer.step, cfg.train.steps)
    else:
        ctx.logger.log({"data/demo_episodes": cfg.data.num_demos,
                        "data/expert_labels": train_data.shape[0]}, step=0)
        log.info("training bc for %d gradient steps", cfg.train.steps)
    train_start = time.perf_counter()
    metrics = trainer.train(cfg.train.steps, start=trainer.step)
    train_s = time.perf_counter() - train_start
    policy = on_host(policy)  # evaluated, and handed on, where collection runs
    final = ctx.evaluate(policy, final=True)
    final["val_loss"] = metrics["train/val_loss"]
    final["val_action_error"] = metrics["train/val_action_error"]
    data = {"demo_episodes": cfg.data.num_demos, "expert_labels": int(train_data.shape[0])}
    if dataset.metadata.get("reference_scores"):  # a dataset's own random and expert returns (Minari's)
        data["reference_scores"] = dataset.metadata["reference_scores"]
    return AlgorithmResult(
        eval=final,
        data=data,
        policy=policy,
        train_s=train_s,
        collect_s=collect_s,
        step=trainer.step,
    )
