"""What ``algo=gail``, ``algo=airl`` and ``algo=sqil`` share: imitation on an off-policy SAC learner.

Each trains SAC (:class:`~torchrl_il.trainers.SoftActorCritic`) on a reward it makes
of the demonstrations instead of the environment's, whose reward is only logged:

- :class:`ImitationSAC` holds the demonstrations and records, at each evaluation, the
  learner's own environment steps (``env_steps``) beside the expert's labels, which stay
  at the demonstrations' size (``expert_labels``): the expert is asked for nothing more.
- :class:`AdversarialSAC` adds a discriminator trained alongside, one update every
  ``disc_every`` collected steps on an expert batch against a replay batch, with the
  gradient penalty on its logits (:func:`~torchrl_il.objectives.logit_gradient_penalty`),
  its own optimizer and checkpointed state; a subclass says what the discriminator is
  (:meth:`~AdversarialSAC.discriminator_logits`) and what reward it gives.
- :func:`run_off_policy` is the run: demonstrations, the actor (optionally BC
  pre-trained), a resume from the checkpoint in the run's folder (``<algo>/``), training,
  the final evaluation and the result.

The tasks these run on never terminate (episodes end by the time limit), so no
absorbing-state correction is needed; a truncation is not a termination to SAC.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import ProbabilisticActor

from torchrl_il import keys
from torchrl_il.algorithms.behavioral_cloning import get_demonstrations
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.data import split_by_episode
from torchrl_il.objectives import build_learner, logit_gradient_penalty
from torchrl_il.policies.networks import fit_input_normalizers
from torchrl_il.runs import DivergenceError, check_identity, nonfinite_value, run_identity
from torchrl_il.trainers import BCTrainer, SACSettings, SoftActorCritic, make_replay_buffer
from torchrl_il.trainers.checkpoint import none_to_nan
from torchrl_il.trainers.sac import CHECKPOINT_FILE

__all__ = ["AdversarialSAC", "ImitationSAC", "adversarial_options", "run_off_policy", "sac_settings"]

log = logging.getLogger(__name__)


class ImitationSAC(SoftActorCritic):
    """SAC on a reward made of the demonstrations; records environment steps and expert labels.

    Args:
        task, settings, run_dir, logger, seed, evaluate, actor: as for
            :class:`~torchrl_il.trainers.SoftActorCritic`.
        demonstrations: the expert's transitions, with ``"observation"`` and ``"expert_action"``
            (and ``("next", "observation")`` where a subclass needs the next state).
    """

    #: the per-evaluation numbers (besides the return) that the run's result records
    RECORDED: tuple[str, ...] = ()

    def __init__(self, task: str, settings: SACSettings, run_dir: str | Path, logger, *,
                 demonstrations: TensorDictBase, **kwargs) -> None:
        super().__init__(task, settings, run_dir, logger, **kwargs)
        self.expert_obs = demonstrations.get(keys.OBSERVATION).float()
        self.expert_act = demonstrations.get(keys.EXPERT_ACTION).float()

    @property
    def expert_labels(self) -> int:
        """The expert's labelled transitions: the demonstrations, whatever the number of steps."""
        return int(self.expert_obs.shape[0])

    def evaluation_numbers(self) -> dict:
        """What a subclass adds to each evaluation's record (:attr:`RECORDED`)."""
        return {}

    def evaluate(self) -> dict:
        summary = super().evaluate()
        numbers = self.evaluation_numbers()
        summary.update(numbers)
        self.logger.log({f"eval/{k}": v for k, v in numbers.items()}
                        | {"data/env_steps": self.steps, "data/expert_labels": self.expert_labels}, step=self.steps)
        return summary


class AdversarialSAC(ImitationSAC):
    """SAC on a discriminator's reward, the discriminator trained alongside.

    Args:
        task, settings, run_dir, logger, demonstrations, seed, evaluate, actor: as for :class:`ImitationSAC`.
        disc_lr: its learning rate.
        disc_every: one discriminator update per this many collected environment steps.
        grad_penalty: the weight of the gradient penalty on the logits
            (:func:`~torchrl_il.objectives.logit_gradient_penalty`); 0 turns it off.
        reward_clip: the reward is clipped to ``[-reward_clip, reward_clip]``.

    A subclass sets :attr:`disc_module` (the module whose parameters are trained and
    whose state is checkpointed) and gives :meth:`expert_batch`, :meth:`learner_batch` (the inputs of each side,
    one TensorDict each), :meth:`discriminator_logits` (a batch's logits),
    :meth:`penalty_inputs` (what the penalty differentiates) and :meth:`discriminator_loss`.
    """

    RECORDED = ("disc_accuracy",)

    def __init__(self, task: str, settings: SACSettings, run_dir: str | Path, logger, *,
                 demonstrations: TensorDictBase, disc_lr: float = 3e-4,
                 disc_every: int = 8, grad_penalty: float = 1.0, reward_clip: float = 10.0, **kwargs) -> None:
        super().__init__(task, settings, run_dir, logger, demonstrations=demonstrations, **kwargs)
        if disc_every < 1:
            raise ValueError(f"algo.disc_every must be at least 1, got {disc_every}")
        if reward_clip <= 0:
            raise ValueError(f"algo.reward_clip must be positive, got {reward_clip}")
        if grad_penalty < 0:
            raise ValueError(f"algo.grad_penalty must be at least 0, got {grad_penalty}")
        #: what the discriminator's optimizer trains and the checkpoint holds; set by the subclass
        self.disc_module: torch.nn.Module | None = None
        self._disc_optimizer: torch.optim.Optimizer | None = None
        self.disc_lr = disc_lr
        self.disc_every = disc_every
        self.grad_penalty = grad_penalty
        self.reward_clip = reward_clip
        self.disc_updates = 0
        self._disc_owed = 0
        self.last_disc = {"accuracy": float("nan"), "expert_accuracy": float("nan"),
                          "learner_accuracy": float("nan"), "loss": float("nan")}

    # -- what a subclass says -----------------------------------------------------------

    def expert_batch(self, n: int) -> TensorDict:
        """``n`` expert transitions drawn at random, as the discriminator reads them."""
        raise NotImplementedError

    def learner_batch(self, sample: TensorDictBase) -> TensorDict:
        """The discriminator's inputs of a replay sample."""
        raise NotImplementedError

    def discriminator_logits(self, batch: TensorDictBase) -> torch.Tensor:
        """``[n, 1]``: the log-odds that each transition of ``batch`` is the expert's."""
        raise NotImplementedError

    def penalty_inputs(self) -> tuple[tuple, Callable[..., torch.Tensor]]:
        """The keys whose gradient the penalty bounds, and the logits as a function of them."""
        raise NotImplementedError

    def discriminator_loss(self, expert: TensorDict, learner: TensorDict) -> tuple[torch.Tensor, dict]:
        """The discriminator's classification loss (no penalty) and its diagnostics."""
        raise NotImplementedError

    # -- the discriminator's update -------------------------------------------------------

    def reward_of(self, batch: TensorDictBase) -> torch.Tensor:
        """The learner's reward for a replay batch: the discriminator's log-odds, clipped; ``[n, 1]``."""
        with torch.no_grad():
            logits = self.discriminator_logits(self.learner_batch(batch))
        return logits.clamp(-self.reward_clip, self.reward_clip)

    def discriminator_step(self, stats: bool = True) -> dict | None:
        """One update of the discriminator on an expert batch against a learner batch.

        With ``stats``, also measures its accuracy on that batch after the update, keeps
        it as :attr:`last_disc` and returns it.
        """
        n = self.settings.batch_size
        expert = self.expert_batch(n)
        learner = self.learner_batch(self.buffer.sample())  # the buffer draws batches of settings.batch_size
        loss, out = self.discriminator_loss(expert, learner)
        gp = torch.zeros(())
        if self.grad_penalty > 0:
            names, logits_of = self.penalty_inputs()
            gp = logit_gradient_penalty(logits_of, [expert.get(k) for k in names], [learner.get(k) for k in names],
                                        weight=self.grad_penalty)
        total = loss + gp
        if not bool(torch.isfinite(total)):  # before the step: the discriminator stays as it was
            raise DivergenceError(
                f"training diverged at discriminator update {self.disc_updates + 1}: its loss is "
                f"{nonfinite_value(total.item())} (algo.disc_lr={self.disc_lr} may be too high)"
            )
        self.disc_optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.disc_optimizer.step()
        self.disc_updates += 1
        if not stats:
            return None
        with torch.no_grad():
            expert_acc = (self.discriminator_logits(expert) > 0).float().mean().item()
            learner_acc = (self.discriminator_logits(learner) < 0).float().mean().item()
        self.last_disc = {"accuracy": (expert_acc + learner_acc) / 2, "expert_accuracy": expert_acc,
                          "learner_accuracy": learner_acc, "loss": loss.item(), "grad_penalty": gp.item(), **out}
        return self.last_disc

    @property
    def disc_optimizer(self) -> torch.optim.Optimizer:
        """Adam over the discriminator's parameters, made on first use."""
        if self._disc_optimizer is None:
            self._disc_optimizer = torch.optim.Adam(self.disc_module.parameters(), lr=self.disc_lr)
        return self._disc_optimizer

    # -- the hooks of SoftActorCritic --------------------------------------------------

    def after_collect(self, batch) -> None:
        self._disc_owed += batch.numel()
        if len(self.buffer) < self.settings.batch_size:
            return
        steps, self._disc_owed = divmod(self._disc_owed, self.disc_every)
        # Accuracy is measured after the batch's last update only: what is logged and evaluated.
        stats = None
        for i in range(steps):
            stats = self.discriminator_step(stats=i == steps - 1)
        # The discriminator's statistics about every 100 of its updates (once per batch that crosses
        # a multiple of 100), as the SAC losses are logged: enough points for a curve, few host syncs.
        if stats is not None and self.disc_updates % 100 < max(1, batch.numel() // self.disc_every):
            self.logger.log({f"train/disc_{k}": v for k, v in stats.items()}, step=self.steps)

    def relabel(self, batch):
        batch.set((keys.NEXT, keys.REWARD), self.reward_of(batch))
        return batch

    def evaluation_numbers(self) -> dict:
        return {"disc_accuracy": self.last_disc["accuracy"], "disc_updates": self.disc_updates}

    def extra_state(self) -> dict:
        return {"disc": self.disc_module.state_dict(), "disc_optimizer": self.disc_optimizer.state_dict()}

    def extra_metadata(self) -> dict:
        return {"disc_updates": self.disc_updates, "disc_owed": self._disc_owed, "last_disc": self.last_disc}

    def load_extra_state(self, state: dict, metadata: dict) -> None:
        self.disc_module.load_state_dict(state["disc"])
        self.disc_optimizer.load_state_dict(state["disc_optimizer"])
        self.disc_updates = metadata["disc_updates"]
        self._disc_owed = metadata["disc_owed"]
        self.last_disc = none_to_nan(metadata["last_disc"])


def sac_settings(cfg) -> SACSettings:
    """The SAC learner's settings from an off-policy ``algo`` node and the run's ``env``, ``train``, ``eval``."""
    algo = cfg.algo
    return SACSettings(
        total_steps=algo.env_steps, init_random_steps=algo.init_random_steps, num_envs=cfg.env.num_envs,
        frames_per_batch=algo.frames_per_batch, updates_per_frame=algo.updates_per_frame,
        batch_size=cfg.train.batch_size, buffer_size=algo.buffer_size, num_cells=list(algo.critic_num_cells),
        lr=algo.sac_lr, gamma=algo.gamma, tau=algo.tau, alpha_init=algo.alpha_init, eval_every=algo.eval_every,
        eval_episodes=cfg.eval.episodes, eval_seed=cfg.eval.seed, checkpoint_every=algo.checkpoint_every,
        progress=cfg.train.progress, compile=algo.compile,
    )


def _bc_pretrain(ctx: RunContext, loss, demos, steps: int) -> None:
    """``steps`` BC gradient steps on the demonstrations, before SAC starts from the actor."""
    cfg = ctx.cfg
    buffer = make_replay_buffer(demos, loss, batch_size=cfg.train.batch_size)
    trainer = BCTrainer(loss, buffer, lr=cfg.train.lr, logger=ctx.logger, progress=cfg.train.progress)
    trainer.train(steps)


def adversarial_options(algo) -> dict:
    """The discriminator's options of an ``algo`` node (``gail``, ``airl``), as the trainers take them."""
    return {"disc_num_cells": tuple(algo.disc_num_cells), "disc_lr": algo.disc_lr, "disc_every": algo.disc_every,
            "grad_penalty": algo.grad_penalty, "reward_clip": algo.reward_clip}


def run_off_policy(ctx: RunContext, trainer_class: type[ImitationSAC], options: dict, *,
                   settings: tuple[str, ...] = ()) -> AlgorithmResult:
    """Demonstrations, then SAC on the trainer's reward; resumes a run found in its directory.

    Args:
        ctx: the run.
        trainer_class: the algorithm's trainer, built on the run's task, SAC settings
            (:func:`sac_settings`), demonstrations and actor, with its checkpoints in ``<algo>/``.
        options: the trainer's own keyword arguments.
        settings: the ``algo`` options recorded in the result besides the budgets.
    """
    cfg = ctx.cfg
    name = cfg.algo.name
    if cfg.policy.name != "gaussian" or cfg.backbone.name != "mlp":
        raise ValueError(
            f"algo={name} trains its actor with SAC, which needs a reparameterizable policy: "
            f"policy=gaussian with backbone=mlp, got policy={cfg.policy.name} backbone={cfg.backbone.name}"
        )
    state_dir = ctx.output_dir / name
    check_identity(ctx.output_dir, run_identity(cfg), resuming=(state_dir / CHECKPOINT_FILE).exists(),
                   holds="the checkpoint")
    start = time.perf_counter()
    dataset = get_demonstrations(ctx)
    demos, _ = split_by_episode(dataset, cfg.data.val_episodes)
    collect_s = time.perf_counter() - start
    # The BC loss trains the actor only when algo.bc_steps > 0 (BC pre-training).
    actor, bc_loss = build_learner(cfg, ctx.env.observation_spec[keys.OBSERVATION], ctx.env.action_spec)
    if not isinstance(actor, ProbabilisticActor):
        raise ValueError(
            f"algo={name} needs the learner to see the plain observation: backbone.observation=full, "
            "backbone.previous_action=false, backbone.angles=raw"
        )
    fit_input_normalizers(actor, demos.get(keys.OBSERVATION))
    algo = cfg.algo
    trainer = trainer_class(cfg.env.name, sac_settings(cfg), state_dir, ctx.logger, demonstrations=demos,
                            seed=cfg.seed, evaluate=ctx.evaluate, actor=actor, **options)
    labels = trainer.expert_labels
    ctx.logger.log({"data/demo_episodes": cfg.data.num_demos, "data/expert_labels": labels}, step=0)
    if (state_dir / CHECKPOINT_FILE).exists():
        trainer.load()
        if trainer.steps > algo.env_steps:
            raise ValueError(
                f"run folder {ctx.output_dir} already holds a checkpoint at {trainer.steps} environment steps "
                f"and algo.env_steps={algo.env_steps} asks for fewer; pass algo.env_steps={trainer.steps} or more, "
                "or use another run folder"
            )
        log.info("resumed %s at %d environment steps", name, trainer.steps)
    elif algo.bc_steps > 0:
        _bc_pretrain(ctx, bc_loss, demos, algo.bc_steps)
    train_start = time.perf_counter()
    trainer.train()
    # The final evaluation is the trainer's at the last step (made now if it has none there).
    if trainer.last_evaluation is None or trainer.history[-1]["step"] != trainer.steps:
        trainer.evaluate()
    trainer.save()
    train_s = time.perf_counter() - train_start
    # The final evaluation on all the evaluation episodes (the ones along the run take fewer).
    final = dict(ctx.evaluate(actor, final=True))
    final.update({k: trainer.history[-1].get(k) for k in trainer.RECORDED})
    evaluations = [
        {"env_steps": h["step"], "expert_labels": labels, "normalized_return": h.get("normalized_return"),
         "return_mean": h["return_mean"], **{k: h.get(k) for k in trainer.RECORDED}}
        for h in trainer.history
    ]
    recorded = {key: algo[key] for key in ("env_steps", "bc_steps", "init_random_steps", *settings)}
    return AlgorithmResult(
        eval=final, data={"demo_episodes": cfg.data.num_demos, "expert_labels": labels, "env_steps": trainer.steps},
        policy=actor, train_s=train_s, collect_s=collect_s, step=trainer.steps, evaluations=evaluations,
        algo_settings=recorded)
