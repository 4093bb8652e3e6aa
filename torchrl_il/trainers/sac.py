"""Soft actor-critic (Haarnoja et al., 2018) from TorchRL's pieces: how the locomotion experts are learned.

The agent is TorchRL's: a ``ProbabilisticActor`` with a ``TanhNormal`` head, two Q
networks in one ``ValueOperator`` (``SACLoss`` vmaps over its copies), ``SACLoss`` with a
learned temperature, ``SoftUpdate`` target networks, a ``Collector`` over the task's
batched environment (uniform random actions for the first ``init_random_steps``) and a
``TensorDictReplayBuffer``. The loop uses ``torchrl.trainers``' hooks for what they do
unchanged: ``ReplayBufferTrainer`` extends the buffer with each collected batch and samples
from it, ``TargetNetUpdaterHook`` steps the target networks after each update and
``UpdateWeights`` passes the new weights to the collector after a batch's updates.

The loop itself is ours rather than ``torchrl.trainers.Trainer``'s: updates are owed per
collected frame after the random phase (``updates_per_frame`` may be fractional, and
the count carries across batches and a resume), the loss and gradients are checked
finite before each step (:class:`~torchrl_il.runs.DivergenceError`), evaluations and
checkpoints fall on step multiples, and a checkpoint must resume exactly without
unpickling anything: ``Trainer``'s checkpoints are pickled objects and its replay buffer
dumps write pickles, while ours are plain state dicts and JSON
(:mod:`torchrl_il.trainers.checkpoint`) with the buffer as checked tensor files.
:class:`SoftActorCritic` adds periodic evaluation with the deterministic actor and the
export of that actor as a plain state dict with its metadata
(:func:`torchrl_il.experts.learned.save_learned_expert`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators
from torchrl.trainers import ReplayBufferTrainer, TargetNetUpdaterHook, UpdateWeights
from tqdm.auto import tqdm

from torchrl_il import keys
from torchrl_il.envs import action_bounds, make_env
from torchrl_il.evaluation import evaluate as evaluate_policy
from torchrl_il.experts.learned import actor_mlp
from torchrl_il.data.tensor_files import (
    DatasetError,
    atomic_folder,
    read_json,
    read_tensor_table,
    write_tensor_table,
)
from torchrl_il.io import CheckpointError, atomic_write_json
from torchrl_il.loggers import MetricLogger
from torchrl_il.runs import DivergenceError, RunStopped, nonfinite_value, stop_requested
from torchrl_il.trainers.sac_step import CompiledSACStep, sac_step_unsupported
from torchrl_il.trainers.settings import SACSettings
from torchrl_il.trainers.checkpoint import (
    find_companion,
    load_checkpoint,
    load_metadata,
    metadata_path,
    none_to_nan,
    save_checkpoint,
    settle_companion,
)

__all__ = ["SoftActorCritic", "make_sac_actor", "make_sac_qvalue"]

log = logging.getLogger(__name__)

CHECKPOINT_FILE = "checkpoint.pt"
BUFFER_DIR = "replay_buffer"
METADATA_FILE = "metadata.json"
TENSORS_DIR = "tensors"
BUFFER_FORMAT = 2
#: What the torch file holds (state dicts, tensors, the step) and what its JSON metadata holds.
STATE_FIELDS = ("loss", "optimizer", "steps", "best_actor_state", "torch_rng")
METADATA_FIELDS = ("task", "settings", "updates", "train_s", "history")


def make_sac_actor(obs_dim: int, action_spec, num_cells=(256, 256)) -> ProbabilisticActor:
    """TorchRL's SAC actor: an MLP to ``(loc, scale)``, a ``TanhNormal`` bounded to the action range.

    The MLP is ``actor.module[0].module[0]``; its deterministic action is the squashed
    ``loc``, which is what :class:`~torchrl_il.experts.learned.LearnedExpert` computes
    from the exported weights.
    """
    low, high = action_bounds(action_spec)
    net = actor_mlp(obs_dim, low.numel(), num_cells)
    module = TensorDictModule(
        nn.Sequential(net, NormalParamExtractor(scale_mapping="biased_softplus_1.0")),
        in_keys=[keys.OBSERVATION], out_keys=["loc", "scale"],
    )
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=[keys.ACTION],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high, "tanh_loc": False},
        return_log_prob=False,
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_sac_qvalue(obs_dim: int, action_dim: int, num_cells=(256, 256)) -> ValueOperator:
    """A Q network reading ``"observation"`` and ``"action"``; ``SACLoss`` makes the copies."""
    net = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(num_cells),
              activation_class=nn.ReLU)
    return ValueOperator(net, in_keys=[keys.OBSERVATION, keys.ACTION], out_keys=["state_action_value"])


class SoftActorCritic:
    """Trains a SAC agent on a registered task, with checkpoints, resume and export.

    Args:
        task: a registered task name.
        settings: the run's :class:`SACSettings`.
        run_dir: where checkpoints (``checkpoint.pt`` and ``replay_buffer/``) go.
        logger: the run's :class:`~torchrl_il.loggers.MetricLogger`.
        seed: seeds torch and the environments (environment ``i`` gets ``seed + i``).
        evaluate: ``evaluate(actor) -> {"return_mean": ..., ...}`` with the deterministic
            actor; defaults to :func:`torchrl_il.evaluation.evaluate` on ``eval_episodes``
            episodes from ``settings.eval_seed``. Every number it returns is kept in :attr:`history`.
        actor: the actor to train, a ``ProbabilisticActor`` with a reparameterizable
            distribution writing ``"action"``; defaults to :func:`make_sac_actor`.

    Subclasses change what SAC learns from through two hooks: :meth:`relabel` (the
    reward of a sampled batch; adversarial imitation puts the discriminator's there)
    and :meth:`after_collect` (work on each collected batch), and checkpoint their own
    state through :meth:`extra_state` (state dicts) and :meth:`extra_metadata` (JSON), read
    back by :meth:`load_extra_state`.

    Example:
        >>> import tempfile
        >>> from torchrl_il.loggers import MetricLogger
        >>> trainer = SoftActorCritic("pendulum_swingup", SACSettings(total_steps=64, init_random_steps=32,
        ...     num_envs=2, frames_per_batch=32, batch_size=16, eval_every=0, checkpoint_every=0,
        ...     eval_episodes=1, progress=False, compile=False), tempfile.mkdtemp(), MetricLogger(None))
        >>> trainer.train()["steps"]
        64
    """

    def __init__(
        self,
        task: str,
        settings: Any,
        run_dir: str | Path,
        logger: MetricLogger,
        *,
        seed: int = 0,
        evaluate: Callable[[nn.Module], dict] | None = None,
        actor: ProbabilisticActor | None = None,
    ) -> None:
        self.task = task
        self.settings = settings
        self.run_dir = Path(run_dir)
        self.logger = logger
        self.seed = seed
        torch.manual_seed(seed)
        probe = make_env(task, num_envs=1)
        self.obs_dim = probe.observation_spec[keys.OBSERVATION].shape[-1]
        self.action_spec = probe.action_spec[0]
        probe.close()
        s = settings
        self.actor = actor if actor is not None else make_sac_actor(self.obs_dim, self.action_spec, s.num_cells)
        qvalue = make_sac_qvalue(self.obs_dim, self.action_spec.shape[-1], s.num_cells)
        self.loss = SACLoss(self.actor, qvalue, num_qvalue_nets=2, loss_function="l2",
                            alpha_init=s.alpha_init, action_spec=self.action_spec)
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=s.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=s.tau)
        self.optimizer = torch.optim.Adam(
            [
                {"params": list(self.loss.actor_network_params.flatten_keys().values())},
                {"params": list(self.loss.qvalue_network_params.flatten_keys().values())},
                {"params": [self.loss.log_alpha]},
            ],
            lr=s.lr,
        )
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(s.buffer_size), batch_size=s.batch_size
        )
        self._replay = ReplayBufferTrainer(self.buffer)
        self._update_targets = TargetNetUpdaterHook(self.target_updater)
        #: the whole update as one compiled graph (settings.compile), or ``None``: the eager update
        self.compiled_step: CompiledSACStep | None = None
        if s.compile:
            reason = sac_step_unsupported(self.loss, self.optimizer, self.target_updater)
            if reason is None:
                self.compiled_step = CompiledSACStep(self.loss, self.optimizer, self.target_updater)
            else:
                log.info("SAC updates eagerly: %s", reason)
        self._evaluate = evaluate or self._default_evaluate
        self.steps = 0
        self.updates = 0
        self.train_s = 0.0
        self.history: list[dict] = []
        #: the actor MLP's weights at its best evaluation so far
        self.best_actor_state: dict[str, torch.Tensor] | None = None
        #: what the last evaluation of this session returned, whole (``None`` before the first)
        self.last_evaluation: dict | None = None

    @property
    def best_return(self) -> float:
        """The best evaluation return so far (``-inf`` before the first evaluation)."""
        return max((h["return_mean"] for h in self.history), default=float("-inf"))

    @property
    def actor_net(self) -> nn.Module:
        """The actor's MLP (observation to ``(loc, scale)`` parameters), what is exported."""
        return self.actor.module[0].module[0]

    # -- evaluation -------------------------------------------------------------------

    def _default_evaluate(self, actor: nn.Module) -> dict:
        result = evaluate_policy(actor, task=self.task, episodes=self.settings.eval_episodes,
                          seed=self.settings.eval_seed, interaction="deterministic")
        return result.summary()

    def evaluate(self) -> dict:
        """Evaluates the deterministic actor; logs and records the result."""
        start = time.perf_counter()
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            self.last_evaluation = self._evaluate(self.actor)
        numbers = {k: float(v) for k, v in self.last_evaluation.items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool)}
        numbers.setdefault("return_std", 0.0)
        if numbers["return_mean"] > self.best_return:
            self.best_actor_state = {k: v.detach().clone() for k, v in self.actor_net.state_dict().items()}
        summary = {"step": self.steps, "updates": self.updates, "train_s": self.train_s, **numbers,
                   "eval_s": time.perf_counter() - start}
        self.history.append(summary)
        self.logger.log({f"eval/{k}": v for k, v in numbers.items()} | {"time/train_s": self.train_s},
                        step=self.steps)
        log.info("step %d: return %.1f", self.steps, summary["return_mean"])
        return summary

    # -- checkpoints --------------------------------------------------------------------

    def save(self, path: str | Path | None = None) -> Path:
        """Writes a checkpoint from which :meth:`load` resumes: networks, optimizer, buffer, counters.

        One checkpoint of :mod:`torchrl_il.trainers.checkpoint`: the state dicts (networks,
        optimizer, best actor, random state) in ``checkpoint.pt``, read back with
        ``weights_only=True``; the counters, settings and evaluation history in
        ``checkpoint.json``; the replay buffer beside them as raw tensor files and JSON
        (``replay_buffer/``), stamped with the step it was taken at.
        """
        path = Path(path) if path is not None else self.run_dir / CHECKPOINT_FILE
        state = {
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "steps": self.steps,
            "best_actor_state": self.best_actor_state,
            "torch_rng": torch.get_rng_state(),
            "extra": self.extra_state(),
        }
        metadata = {
            "kind": type(self).__name__,
            "task": self.task,
            "settings": dataclasses.asdict(self.settings),
            "updates": self.updates,
            "train_s": self.train_s,
            "history": self.history,
            "extra": self.extra_metadata(),
        }
        return save_checkpoint(path, state, step=self.steps, metadata=metadata,
                               folders={BUFFER_DIR: self._write_buffer})

    def _write_buffer(self, folder: Path) -> None:
        n = len(self.buffer)
        data = self.buffer.storage._storage[:n] if n else TensorDict(batch_size=[0])
        writer = {k: int(v) for k, v in self.buffer._writer.state_dict().items() if isinstance(v, int)}
        with atomic_folder(folder, replace=True) as tmp:
            table = write_tensor_table(data, tmp / TENSORS_DIR)
            atomic_write_json({"format_version": BUFFER_FORMAT, "steps": self.steps, "length": n,
                               "capacity": self.settings.buffer_size, "writer": writer, "tensors": table},
                              tmp / METADATA_FILE)

    def extra_state(self) -> dict:
        """The state dicts a subclass adds to the checkpoint."""
        return {}

    def extra_metadata(self) -> dict:
        """The numbers a subclass adds to the checkpoint's JSON metadata."""
        return {}

    def load_extra_state(self, state: dict, metadata: dict) -> None:
        """Restores what :meth:`extra_state` and :meth:`extra_metadata` returned."""

    def load(self, path: str | Path | None = None) -> None:
        """Restores a checkpoint written by :meth:`save` for the same task and networks.

        The checkpoint is read as weights only and the replay buffer from its tensor
        files, checked against their table; no pickle is opened.

        Raises:
            FileNotFoundError: no checkpoint at ``path``.
            CheckpointError: the checkpoint cannot be read safely, or was written in
                the old pickled layout (the message says to remove it).
            DatasetError: its replay buffer is missing, corrupt or from another step.
            ValueError: the checkpoint is for another task or other networks.
        """
        path = Path(path) if path is not None else self.run_dir / CHECKPOINT_FILE
        if not path.exists():
            raise FileNotFoundError(f"no SAC checkpoint at {path}")
        old_layout = (path.parent / BUFFER_DIR / "prefetch.pkl").exists() or \
            (path.parent / BUFFER_DIR / "storage").exists()
        stale = f"remove {path} and {path.parent / BUFFER_DIR} to start afresh"
        try:
            state, _ = load_checkpoint(path, what="SAC checkpoint", with_metadata=False)
        except CheckpointError as err:
            raise CheckpointError(f"{err}; if it was written by an older version, {stale}") from None
        if old_layout:
            raise CheckpointError(f"SAC checkpoint {path} was written in the old pickled layout "
                                  f"({BUFFER_DIR}/prefetch.pkl), which is not read: {stale}")
        missing = [k for k in STATE_FIELDS if k not in state]
        if missing:
            raise CheckpointError(f"SAC checkpoint {path} lacks {', '.join(missing)}: {stale}")
        try:
            meta = load_metadata(path, state["steps"], what="SAC checkpoint")
        except CheckpointError as err:
            raise CheckpointError(f"{err}: {stale}") from None
        missing = [k for k in METADATA_FIELDS if k not in meta]
        if missing:
            raise CheckpointError(f"SAC checkpoint metadata {metadata_path(path)} lacks {', '.join(missing)}: {stale}")
        if meta["task"] != self.task:
            raise ValueError(f"checkpoint {path} is for task {meta['task']!r}, not {self.task!r}")
        if tuple(meta["settings"]["num_cells"]) != tuple(self.settings.num_cells):
            raise ValueError(
                f"checkpoint {path} has num_cells {meta['settings']['num_cells']}, "
                f"the run asks for {list(self.settings.num_cells)}"
            )
        data, writer = self._read_buffer(path, state["steps"])
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.empty()
        if data.shape[0]:
            self.buffer.storage.set(torch.arange(data.shape[0]), data)
        self.buffer._writer.load_state_dict(writer)
        self.steps = state["steps"]
        self.updates = meta["updates"]
        self.train_s = meta["train_s"]
        self.history = [none_to_nan(h) for h in meta["history"]]
        self.best_actor_state = state["best_actor_state"]
        torch.set_rng_state(state["torch_rng"])
        self.load_extra_state(state.get("extra", {}), meta.get("extra", {}))

    def _read_buffer(self, path: Path, steps: int):
        """The replay buffer written with checkpoint ``path`` (taken at ``steps``) and its writer's state."""
        target = path.parent / BUFFER_DIR

        def stamp(folder: Path):
            if not (folder / METADATA_FILE).is_file():
                return None
            return read_json(folder / METADATA_FILE, what="replay buffer metadata").get("steps")

        folder = find_companion(target, steps, stamp, checkpoint=path, what="replay buffer", error=DatasetError)
        where = folder / METADATA_FILE
        meta = read_json(where, what="replay buffer metadata")
        for name in ("format_version", "length", "capacity", "writer", "tensors"):
            if name not in meta:
                raise DatasetError(f"replay buffer metadata {where} lacks the field {name}")
        length, capacity = meta["length"], meta["capacity"]
        if meta["format_version"] != BUFFER_FORMAT or not isinstance(length, int) or not isinstance(capacity, int) \
                or not 0 <= length <= min(capacity, self.settings.buffer_size) \
                or not isinstance(meta["writer"], dict):
            raise DatasetError(f"replay buffer metadata {where}: format_version {meta['format_version']!r}, "
                               f"length {length!r}, capacity {capacity!r} do not fit a buffer of "
                               f"{self.settings.buffer_size} (settings.buffer_size)")
        if length == 0:
            data = TensorDict(batch_size=[0])
        else:
            data = read_tensor_table(folder / TENSORS_DIR, meta["tensors"], length=length, where=str(where))
        # Killed between the checkpoint and the swap: finish the swap, so that the next
        # save may overwrite the pending folder.
        settle_companion(folder, target)
        return data, meta["writer"]

    # -- training -----------------------------------------------------------------------

    def relabel(self, batch):
        """The batch SAC learns from: the environment's reward here; subclasses replace it."""
        return batch

    def after_collect(self, batch) -> None:
        """Called with each collected batch once it is in the buffer."""

    def sample_batch(self):
        """The batch of one SAC update: a replay sample, relabelled (:meth:`relabel`)."""
        return self.relabel(self._replay.sample(None))

    def _diverged(self, what: str) -> DivergenceError:
        return DivergenceError(f"training diverged at SAC update {self.updates + 1}: {what} "
                               f"(the learning rate {self.settings.lr} may be too high)")

    def _update(self) -> dict[str, torch.Tensor]:
        batch = self.sample_batch()
        terms = ("loss_actor", "loss_qvalue", "loss_alpha")
        if self.compiled_step is not None:
            out = self.compiled_step(batch)
            if out is None:  # it could not compile: eager from now on
                self.compiled_step = None
            else:
                # The step wrote nothing where a loss or a gradient was not finite.
                if not bool(out["finite"]):
                    bad = next((k for k in terms if not bool(torch.isfinite(out[k]))), None)
                    raise self._diverged("a gradient is not finite" if bad is None
                                         else f"{bad} is {nonfinite_value(out[bad].item())}")
                self.updates += 1
                return out
        losses = self.loss(batch)
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        # Checked before the step, so that a diverged update leaves the weights as they were.
        if not bool(torch.isfinite(total)):
            bad = next((k for k in terms if not bool(torch.isfinite(losses[k]))), "the summed loss")
            value = losses[bad].item() if bad in terms else total.item()
            raise self._diverged(f"{bad} is {nonfinite_value(value)}")
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        grads = [param.grad for group in self.optimizer.param_groups for param in group["params"]
                 if param.grad is not None]
        if not bool(torch.isfinite(torch.nn.utils.get_total_norm(grads, foreach=True))):
            raise self._diverged("a gradient is not finite")
        self.optimizer.step()
        self._update_targets()
        self.updates += 1
        return losses

    def train(self) -> dict:
        """Trains until ``total_steps`` agent steps, from where a loaded checkpoint left off.

        Returns:
            ``{"steps", "updates", "train_s", "history"}``, ``history`` holding each evaluation.

        Raises:
            RunStopped: the run was asked to stop (:func:`~torchrl_il.runs.stop_requested`);
                the checkpoint holds the state after the last collected batch.
        """
        s = self.settings
        remaining = s.total_steps - self.steps
        if remaining <= 0:
            return self._summary()
        env = make_env(self.task, seed=self.seed + self.steps, num_envs=s.num_envs)
        # A resumed run has its buffer already: no fresh random phase.
        random_steps = max(0, s.init_random_steps - self.steps)
        collector = Collector(
            env, self.actor, frames_per_batch=s.frames_per_batch,
            total_frames=-(-remaining // s.frames_per_batch) * s.frames_per_batch,
            init_random_frames=random_steps, exploration_type=ExplorationType.RANDOM,
        )
        update_weights = UpdateWeights(collector)
        next_eval = self._next_multiple(s.eval_every)
        next_ckpt = self._next_multiple(s.checkpoint_every)
        updates_owed = 0.0
        bar = tqdm(total=s.total_steps, initial=self.steps, desc=f"sac {self.task}", unit="step",
                   disable=not s.progress, mininterval=5.0)
        start = last = time.perf_counter()
        losses = None
        try:
            for batch in collector:
                self._replay.extend(batch.reshape(-1))
                previous = self.steps
                self.steps += batch.numel()
                bar.update(batch.numel())
                self.after_collect(batch)
                # updates_per_frame updates for each frame collected after the random phase
                learning_frames = self.steps - max(previous, s.init_random_steps)
                if learning_frames > 0:
                    updates_owed += learning_frames * s.updates_per_frame
                    n = int(updates_owed)
                    updates_owed -= n
                    for _ in range(n):
                        losses = self._update()
                    update_weights()
                done = batch["next", keys.DONE].squeeze(-1)
                if done.any() and keys.EPISODE_REWARD in batch["next"].keys():
                    returns = batch["next", keys.EPISODE_REWARD].squeeze(-1)[done]
                    self.logger.log({"train/episode_return": returns.mean().item()}, step=self.steps)
                # The losses about every 1000 updates (once per batch that crosses a multiple of 1000):
                # each .item() waits for the update, and a point per update would swamp the dashboard.
                if losses is not None and self.updates % 1000 < s.frames_per_batch * s.updates_per_frame:
                    self.logger.log(
                        {"train/loss_actor": losses["loss_actor"].item(),
                         "train/loss_qvalue": losses["loss_qvalue"].item(),
                         "train/alpha": losses["alpha"].item(),
                         "train/entropy": losses["entropy"].item()},
                        step=self.steps,
                    )
                # Training time: collection and updates, not evaluation or checkpoints.
                self.train_s += time.perf_counter() - last
                if next_eval is not None and self.steps >= next_eval:
                    summary = self.evaluate()
                    bar.set_postfix(ret=f"{summary['return_mean']:.0f}")
                    next_eval = self._next_multiple(s.eval_every)
                if next_ckpt is not None and self.steps >= next_ckpt:
                    self.save()
                    next_ckpt = self._next_multiple(s.checkpoint_every)
                last = time.perf_counter()
                if self.steps >= s.total_steps:
                    break
                if stop_requested() is not None:  # a collected batch is a safe point: saved, then stopped
                    path = self.save()
                    raise RunStopped(stop_requested(), f"{self.steps} environment steps, checkpoint {path}")
        finally:
            collector.shutdown()
            bar.close()
        log.info("trained %d steps (%d updates) in %.0f s", self.steps, self.updates,
                 time.perf_counter() - start)
        return self._summary()

    def _next_multiple(self, every: int) -> int | None:
        if not every:
            return None
        return (self.steps // every + 1) * every

    def _summary(self) -> dict:
        return {"steps": self.steps, "updates": self.updates, "train_s": self.train_s,
                "history": list(self.history)}
