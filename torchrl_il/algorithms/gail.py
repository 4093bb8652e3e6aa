"""``algo=gail``: adversarial imitation with an off-policy learner (Discriminator-Actor-Critic).

A discriminator ``D(s, a)`` learns to tell the expert's demonstrations from the learner's
replay data with TorchRL's ``GAILLoss`` (binary cross-entropy, optional gradient penalty);
the learner is SAC (:class:`~torchrl_il.trainers.SoftActorCritic`) whose reward, computed
afresh for every sampled batch, is the discriminator's log-odds
``log D(s, a) - log(1 - D(s, a))``: positive where a transition looks like the expert's.
The environment's own reward is never used for learning; it is only logged. The expert
is asked for nothing beyond the demonstrations, so ``expert_labels`` stays at the
demonstrations' size while ``env_steps`` (in ``results.json``: the learner's own steps,
the demonstrations' steps not included) grows.

The tasks it is run on here never terminate (episodes end by the time limit), so no
absorbing-state correction is needed; a truncation is not a termination to SAC.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import GAILLoss

from torchrl_il import keys
from torchrl_il.algorithms.behavioral_cloning import get_demonstrations
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.data import split_by_episode
from torchrl_il.objectives import build_learner
from torchrl_il.policies.networks import fit_input_normalizers, make_mlp
from torchrl_il.runs import DivergenceError, check_identity, nonfinite_value, run_identity
from torchrl_il.trainers import BCTrainer, SACSettings, SoftActorCritic, make_replay_buffer
from torchrl_il.trainers.checkpoint import none_to_nan
from torchrl_il.trainers.sac import CHECKPOINT_FILE

__all__ = ["Discriminator", "GAILTrainer", "run_gail"]

log = logging.getLogger(__name__)

STATE_DIR = "gail"
#: where GAILLoss reads the learner's (collector's) transitions
COLLECTOR_OBSERVATION = "collector_observation"
COLLECTOR_ACTION = "collector_action"
#: Where the discriminator writes D(s, a), a probability: GAILLoss reads it under this key,
#: although TorchRL names it "d_logits".
DISCRIMINATOR_PROBABILITY = "d_logits"


class Discriminator(nn.Module):
    """``D(s, a)``: an MLP on the concatenated observation and action, and a sigmoid.

    :meth:`logits` is the pre-sigmoid output, the log-odds that is the learner's reward;
    ``forward`` returns the probability, as ``GAILLoss`` (a binary cross-entropy) wants.
    The input normalizer is fitted on the expert's transitions.
    """

    def __init__(self, obs_dim: int, action_dim: int, num_cells=(256, 256)) -> None:
        super().__init__()
        self.net = make_mlp(obs_dim + action_dim, 1, num_cells=num_cells, activation="relu")

    def logits(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], dim=-1))

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(observation, action))


class GAILTrainer(SoftActorCritic):
    """SAC on the discriminator's reward, with the discriminator trained alongside.

    Args:
        task, settings, run_dir, logger, seed, evaluate, actor: as for
            :class:`~torchrl_il.trainers.SoftActorCritic`.
        demonstrations: the expert's transitions, with ``"observation"`` and
            ``"expert_action"``.
        disc_num_cells: hidden widths of the discriminator.
        disc_lr: its learning rate.
        disc_every: one discriminator update per this many collected environment steps.
        grad_penalty: the gradient penalty's weight (``GAILLoss``'s ``gp_lambda``: the
            two-sided ``(|grad D| - 1)^2`` on mixtures of expert and learner inputs); 0 turns it off.
        reward_clip: the reward is the log-odds clipped to ``[-reward_clip, reward_clip]``.
    """

    def __init__(
        self,
        task: str,
        settings: SACSettings,
        run_dir: str | Path,
        logger,
        *,
        demonstrations: TensorDictBase,
        disc_num_cells=(256, 256),
        disc_lr: float = 3e-4,
        disc_every: int = 8,
        grad_penalty: float = 1.0,
        reward_clip: float = 10.0,
        **kwargs,
    ) -> None:
        super().__init__(task, settings, run_dir, logger, **kwargs)
        if disc_every < 1:
            raise ValueError(f"algo.disc_every must be at least 1, got {disc_every}")
        if reward_clip <= 0:
            raise ValueError(f"algo.reward_clip must be positive, got {reward_clip}")
        self.expert_obs = demonstrations.get(keys.OBSERVATION).float()
        self.expert_act = demonstrations.get(keys.EXPERT_ACTION).float()
        action_dim = self.expert_act.shape[-1]
        self.discriminator = Discriminator(self.obs_dim, action_dim, disc_num_cells)
        fit_input_normalizers(self.discriminator, torch.cat([self.expert_obs, self.expert_act], -1))
        module = TensorDictModule(self.discriminator, in_keys=[keys.OBSERVATION, keys.ACTION],
                                  out_keys=[DISCRIMINATOR_PROBABILITY])
        self.disc_loss = GAILLoss(module, use_grad_penalty=grad_penalty > 0, gp_lambda=grad_penalty)
        self.disc_loss.set_keys(expert_observation=keys.OBSERVATION, expert_action=keys.ACTION,
                                collector_observation=COLLECTOR_OBSERVATION, collector_action=COLLECTOR_ACTION,
                                discriminator_pred=DISCRIMINATOR_PROBABILITY)
        self.disc_optimizer = torch.optim.Adam(self.disc_loss.parameters(), lr=disc_lr)
        self.disc_every = disc_every
        self.reward_clip = reward_clip
        self.disc_updates = 0
        self._disc_owed = 0
        self.last_disc = {"accuracy": float("nan"), "expert_accuracy": float("nan"),
                          "learner_accuracy": float("nan"), "loss": float("nan")}

    # -- discriminator ---------------------------------------------------------------

    def _disc_params(self):
        # GAILLoss keeps the discriminator's parameters functionally; load them in the module.
        return self.disc_loss.discriminator_network_params.to_module(self.disc_loss.discriminator_network)

    def reward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The learner's reward: the discriminator's log-odds, clipped; ``[..., 1]``."""
        with torch.no_grad(), self._disc_params():
            logits = self.discriminator.logits(observation, action)
        return logits.clamp(-self.reward_clip, self.reward_clip)

    def discriminator_step(self, stats: bool = True) -> dict | None:
        """One update of the discriminator on an expert batch against a learner batch.

        With ``stats``, also measures its accuracy on that batch after the update (two
        more forward passes), keeps it as :attr:`last_disc` and returns it.
        """
        n = self.settings.batch_size
        idx = torch.randint(self.expert_obs.shape[0], (n,))
        learner = self.buffer.sample()  # the buffer draws batches of settings.batch_size
        batch = TensorDict({
            keys.OBSERVATION: self.expert_obs[idx],
            keys.ACTION: self.expert_act[idx],
            COLLECTOR_OBSERVATION: learner.get(keys.OBSERVATION),
            COLLECTOR_ACTION: learner.get(keys.ACTION),
        }, [n])
        out = self.disc_loss(batch)
        loss = out["loss"]  # the gradient penalty is already in it
        if not bool(torch.isfinite(loss)):  # before the step: the discriminator stays as it was
            raise DivergenceError(
                f"training diverged at discriminator update {self.disc_updates + 1}: its loss is "
                f"{nonfinite_value(loss.item())} (algo.disc_lr={self.disc_optimizer.param_groups[0]['lr']} "
                "may be too high)"
            )
        self.disc_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.disc_optimizer.step()
        self.disc_updates += 1
        if not stats:
            return None
        with torch.no_grad(), self._disc_params():
            expert_p = self.discriminator(batch[keys.OBSERVATION], batch[keys.ACTION])
            learner_p = self.discriminator(batch[COLLECTOR_OBSERVATION], batch[COLLECTOR_ACTION])
        expert_acc = (expert_p > 0.5).float().mean().item()
        learner_acc = (learner_p < 0.5).float().mean().item()
        gp = out["gp_loss"].item() if "gp_loss" in out.keys() else 0.0
        self.last_disc = {"accuracy": (expert_acc + learner_acc) / 2, "expert_accuracy": expert_acc,
                          "learner_accuracy": learner_acc, "loss": out["loss"].item() - gp, "grad_penalty": gp}
        return self.last_disc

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
        batch.set((keys.NEXT, keys.REWARD), self.reward(batch.get(keys.OBSERVATION), batch.get(keys.ACTION)))
        return batch

    def evaluate(self) -> dict:
        summary = super().evaluate()
        summary["disc_accuracy"] = self.last_disc["accuracy"]
        summary["disc_updates"] = self.disc_updates
        self.logger.log({"eval/disc_accuracy": self.last_disc["accuracy"],
                         "data/env_steps": self.steps, "data/expert_labels": self.expert_obs.shape[0]},
                        step=self.steps)
        return summary

    def extra_state(self) -> dict:
        return {"disc": self.disc_loss.state_dict(), "disc_optimizer": self.disc_optimizer.state_dict()}

    def extra_metadata(self) -> dict:
        return {"disc_updates": self.disc_updates, "disc_owed": self._disc_owed, "last_disc": self.last_disc}

    def load_extra_state(self, state: dict, metadata: dict) -> None:
        self.disc_loss.load_state_dict(state["disc"])
        self.disc_optimizer.load_state_dict(state["disc_optimizer"])
        self.disc_updates = metadata["disc_updates"]
        self._disc_owed = metadata["disc_owed"]
        self.last_disc = none_to_nan(metadata["last_disc"])


def _settings(cfg) -> SACSettings:
    algo = cfg.algo
    return SACSettings(
        total_steps=algo.env_steps, init_random_steps=algo.init_random_steps, num_envs=cfg.env.num_envs,
        frames_per_batch=algo.frames_per_batch, updates_per_frame=algo.updates_per_frame,
        batch_size=cfg.train.batch_size, buffer_size=algo.buffer_size, num_cells=list(algo.critic_num_cells),
        lr=algo.sac_lr, gamma=algo.gamma, tau=algo.tau, alpha_init=algo.alpha_init, eval_every=algo.eval_every,
        eval_episodes=cfg.eval.episodes, eval_seed=cfg.eval.seed, checkpoint_every=algo.checkpoint_every,
        progress=cfg.train.progress,
    )


def _bc_pretrain(ctx: RunContext, loss, demos, steps: int) -> None:
    """``steps`` BC gradient steps on the demonstrations, before SAC starts from the actor."""
    cfg = ctx.cfg
    buffer = make_replay_buffer(demos, loss, batch_size=cfg.train.batch_size)
    trainer = BCTrainer(loss, buffer, lr=cfg.train.lr, logger=ctx.logger, progress=cfg.train.progress)
    trainer.train(steps)


def run_gail(ctx: RunContext) -> AlgorithmResult:
    """Demonstrations, then SAC on the discriminator's reward; resumes a run found in its directory."""
    cfg = ctx.cfg
    if cfg.policy.name != "gaussian" or cfg.backbone.name != "mlp":
        raise ValueError(
            f"algo=gail trains its actor with SAC, which needs a reparameterizable policy: "
            f"policy=gaussian with backbone=mlp, got policy={cfg.policy.name} backbone={cfg.backbone.name}"
        )
    state_dir = ctx.output_dir / STATE_DIR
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
            "algo=gail needs the learner to see the plain observation: backbone.observation=full, "
            "backbone.previous_action=false, backbone.angles=raw"
        )
    fit_input_normalizers(actor, demos.get(keys.OBSERVATION))
    algo = cfg.algo
    trainer = GAILTrainer(
        cfg.env.name, _settings(cfg), state_dir, ctx.logger, demonstrations=demos, seed=cfg.seed,
        evaluate=ctx.evaluate, actor=actor, disc_num_cells=tuple(algo.disc_num_cells),
        disc_lr=algo.disc_lr, disc_every=algo.disc_every, grad_penalty=algo.grad_penalty, reward_clip=algo.reward_clip,
    )
    labels = int(demos.shape[0])
    ctx.logger.log({"data/demo_episodes": cfg.data.num_demos, "data/expert_labels": labels}, step=0)
    if (state_dir / CHECKPOINT_FILE).exists():
        trainer.load()
        if trainer.steps > algo.env_steps:
            raise ValueError(
                f"run folder {ctx.output_dir} already holds a checkpoint at {trainer.steps} environment steps "
                f"and algo.env_steps={algo.env_steps} asks for fewer; pass algo.env_steps={trainer.steps} or more, "
                "or use another run folder"
            )
        log.info("resumed gail at %d environment steps", trainer.steps)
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
    final["disc_accuracy"] = trainer.last_disc["accuracy"]
    evaluations = [
        {"env_steps": h["step"], "expert_labels": labels, "normalized_return": h.get("normalized_return"),
         "return_mean": h["return_mean"], "disc_accuracy": h.get("disc_accuracy")}
        for h in trainer.history
    ]
    settings = {key: algo[key] for key in ("env_steps", "bc_steps", "init_random_steps", "grad_penalty")}
    return AlgorithmResult(
        eval=final, data={"demo_episodes": cfg.data.num_demos, "expert_labels": labels, "env_steps": trainer.steps},
        policy=actor, train_s=train_s, collect_s=collect_s, step=trainer.steps, evaluations=evaluations,
        algo_settings=settings)
