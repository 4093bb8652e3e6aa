"""The behavioral cloning trainer: minibatch gradient steps on a replay buffer the caller owns.

The caller builds the buffer (:func:`make_replay_buffer` does it from a dataset, with the
storage, sampler and batch size a loss needs) and may extend it later (DAgger's
aggregation); the trainer owns the optimizer and the loop. What a loss needs of its data
beyond the stored transitions is one documented hook, :class:`LossData`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.objectives import LossModule
from tqdm.auto import tqdm

from torchrl_il import keys
from torchrl_il.loggers import MetricLogger
from torchrl_il.objectives.backbone import BackboneLoss
from torchrl_il.objectives.chunking import ActionChunkLoss
from torchrl_il.objectives.ensemble import EnsembleBCLoss
from torchrl_il.policies.networks import fit_input_normalizers
from torchrl_il.runs import DivergenceError, RunStopped, nonfinite_value, stop_requested
from torchrl_il.trainers.checkpoint import save_checkpoint
from torchrl_il.trainers.fast_paths import CompiledAdamStep, matmul_precision, summed_loss

__all__ = ["BCTrainer", "LR_SCHEDULES", "LossData", "make_replay_buffer", "resolve_lr_schedule"]

#: :class:`BCTrainer`'s ``lr_schedule`` choices.
LR_SCHEDULES = ("constant", "cosine")


def resolve_lr_schedule(name: str, *, rounds: bool) -> str:
    """``train.lr_schedule`` for one trainer: ``"auto"`` is ``"cosine"`` for a run in
    rounds (each round's learner the end of an annealing) and ``"constant"`` for BC's one
    training; the other choices are themselves.

    Example:
        >>> resolve_lr_schedule("auto", rounds=True), resolve_lr_schedule("auto", rounds=False)
        ('cosine', 'constant')
    """
    if name == "auto":
        return "cosine" if rounds else "constant"
    return name

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LossData:
    """What a loss needs of its training data beyond the stored transitions: the data hook.

    :func:`make_replay_buffer` and :class:`BCTrainer` read it through :meth:`of`, which
    gives a :class:`~torchrl_il.objectives.BackboneLoss` its backbone's needs, an
    :class:`~torchrl_il.objectives.EnsembleBCLoss` its members' (and, once fitted,
    whether their losses run as one vmapped call:
    :meth:`~torchrl_il.objectives.EnsembleBCLoss.check_vectorized`), an
    :class:`~torchrl_il.objectives.ActionChunkLoss` the chunks of labels it trains on
    (precomputed columns, so a minibatch gathers them like any other) and any
    other loss the plain ones (no preparation, independent transitions, the actor's
    input normalizers fitted on the observations). A loss of another shape passes its
    own ``LossData`` to both.

    Attributes:
        prepare: adds the entries the loss reads that are functions of whole episodes
            (a history window, the previous action, the chunk of the next labels) to
            flat transitions ordered by episode and time; ``None``: none.
        sequence_length: steps per training slice for a loss that trains on sequences
            (a recurrent backbone); ``None``: independent transitions.
        slice_from: where slices start: ``"random"`` (TorchRL's ``SliceSampler``) or
            ``"episode_start"``.
        fit_normalizers: fits the policy's input statistics on prepared training data.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.objectives import BehaviorCloningLoss
        >>> from torchrl_il.policies import make_gaussian_policy
        >>> loss = BehaviorCloningLoss(make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,))))
        >>> LossData.of(loss).sequence_length is None
        True
    """

    fit_normalizers: Callable[[TensorDictBase], None]
    prepare: Callable[[TensorDictBase], TensorDictBase] | None = None
    sequence_length: int | None = None
    slice_from: Literal["random", "episode_start"] | None = None

    @classmethod
    def of(cls, loss: LossModule) -> LossData:
        """The data hook of ``loss``."""
        if isinstance(loss, BackboneLoss):
            return cls(fit_normalizers=loss.fit_normalizers, prepare=loss.prepare,
                       sequence_length=loss.sequence_length, slice_from=loss.slice_from)
        if isinstance(loss, EnsembleBCLoss):
            # The members sit behind one backbone configuration (a window backbone has no
            # parameters), so the first member's preparation serves all; each fits its own inputs.
            members = [cls.of(member) for member in loss.member_losses]
            first = members[0]

            def fit_members(data: TensorDictBase) -> None:
                for member in members:
                    member.fit_normalizers(data)
                if first.sequence_length is None:
                    # Whether the members' losses vmap is found eagerly, before a compiled step relies on it.
                    loss.check_vectorized(data[:2])

            return cls(fit_normalizers=fit_members, prepare=first.prepare, sequence_length=first.sequence_length,
                       slice_from=first.slice_from)

        def fit(data: TensorDictBase) -> None:
            fit_input_normalizers(loss.actor_network, data.get(keys.OBSERVATION))

        if isinstance(loss, ActionChunkLoss):
            return cls(fit_normalizers=fit, prepare=loss.prepare)
        return cls(fit_normalizers=fit)

    def prepared(self, data: TensorDictBase) -> TensorDictBase:
        """``data`` with the entries the loss reads added (``data`` itself without ``prepare``)."""
        return self.prepare(data) if self.prepare is not None else data


def make_replay_buffer(
    data: TensorDictBase,
    loss: LossModule,
    *,
    batch_size: int = 256,
    room: int = 0,
    storage_dir: str | Path | None = None,
    loss_data: LossData | None = None,
) -> TensorDictReplayBuffer:
    """A TorchRL replay buffer holding ``data`` as ``loss`` trains on it, for :class:`BCTrainer`.

    The transitions are prepared for the loss (:class:`LossData`) and only the entries
    the loss reads are stored. A loss that trains on independent transitions gets a
    uniform draw of ``batch_size`` transitions (the trainer gathers them from the
    storage itself); a loss that trains on sequences gets ``batch_size //
    sequence_length`` slices per draw, from TorchRL's ``SliceSampler`` (slices anywhere
    inside episodes) or from episode starts.

    Args:
        data: flat transitions ordered by episode and time.
        loss: the loss the buffer feeds.

    Keyword Args:
        batch_size: transitions per gradient step.
        room: transitions that may be added later with :meth:`BCTrainer.extend`; the
            buffer holds ``len(data) + room``.
        storage_dir: keep the buffer in memory-mapped files in this folder
            (``LazyMemmapStorage``) rather than in memory (``LazyTensorStorage``).
        loss_data: the loss's data hook; defaults to ``LossData.of(loss)``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.objectives import BehaviorCloningLoss
        >>> from torchrl_il.policies import make_gaussian_policy
        >>> loss = BehaviorCloningLoss(make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,))))
        >>> demos = TensorDict({"observation": torch.randn(100, 3), "expert_action": torch.zeros(100, 1)}, [100])
        >>> buffer = make_replay_buffer(demos, loss, batch_size=32, room=50)
        >>> len(buffer), buffer.storage.max_size
        (100, 150)
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be at least 1, got {batch_size}")
    if room < 0:
        raise ValueError(f"room must be non-negative, got {room}")
    loss_data = loss_data if loss_data is not None else LossData.of(loss)
    capacity = data.shape[0] + room
    storage = (
        LazyMemmapStorage(capacity, scratch_dir=storage_dir, existsok=True)
        if storage_dir is not None
        else LazyTensorStorage(capacity)
    )
    sampler = None
    length = loss_data.sequence_length
    if length is not None:
        batch_size = max(1, batch_size // length) * length
        if loss_data.slice_from == "random":
            sampler = SliceSampler(slice_len=length, traj_key=keys.EPISODE, strict_length=True)
    buffer = TensorDictReplayBuffer(
        storage=storage, batch_size=batch_size, **({"sampler": sampler} if sampler is not None else {})
    )
    buffer.extend(loss_data.prepared(data).select(*loss.in_keys, strict=False))
    return buffer


def _device_of(module: torch.nn.Module) -> torch.device:
    """The device of ``module``'s first parameter or buffer (the host for one with neither)."""
    for tensor in (*module.parameters(), *module.buffers()):
        return tensor.device
    return torch.device("cpu")


class BCTrainer:
    """Trains a policy by minimizing a BC loss over minibatches of a replay buffer.

    The trainer owns the optimizer (fused ``torch.optim.Adam``) and the loop; the loss
    module owns the loss; the caller owns the buffer (:func:`make_replay_buffer`), whose
    batch size is the step's. Minibatches are drawn uniformly, with replacement. A step
    costs well under a millisecond for the usual MLP policies, so the loop keeps
    per-step overhead low: indices are drawn with ``torch.randint`` and gathered straight
    from the buffer's preallocated storage (the buffer's own ``sample`` costs about as
    much as a forward pass), and ``compile=True`` runs the whole step as one compiled
    graph (:class:`~torchrl_il.trainers.fast_paths.CompiledAdamStep`), with checkpoints
    that are those of ``torch.optim.Adam``. The policy's input normalizers are fitted on
    the buffer's transitions when the trainer is built. After every optimizer step the
    trainer calls ``after_optimizer_step()`` on each module of the loss that defines it
    (the diffusion head moves its acting weights' moving average there).

    Args:
        loss_module: a loss whose ``"loss_*"`` outputs are summed and minimized.
        buffer: the training transitions, as :func:`make_replay_buffer` builds them.

    Keyword Args:
        val_data: held-out transitions (whole episodes) for the validation loss.
        lr: Adam learning rate.
        val_every: validation period, in gradient steps (0: only at the end).
        eval_every: period of ``eval_fn`` calls, in gradient steps (0: never).
        eval_fn: returns ``eval/`` metrics for the current policy.
        logger: where metrics go.
        checkpoint_path: where to write the final checkpoint
            (:func:`~torchrl_il.trainers.checkpoint.save_checkpoint`).
        compile: compile the whole gradient step (gathering, loss, gradient, Adam
            update) with ``torch.compile`` (compilation takes a few seconds to a
            minute, on the first step). If compilation fails the trainer warns and
            trains eagerly. Sequence (recurrent) training always runs eagerly.
        matmul_precision: ``"bfloat16"`` lets oneDNN compute float32 matrix
            products in bfloat16 on CPUs that support it (AMX / AVX-512-BF16), as
            TF32 does on GPUs: parameters, activations and the loss stay float32,
            products lose precision to about 3 significant digits. Faster on such
            CPUs; ``"float32"`` keeps full precision.
        generator: random number generator for the minibatch indices (default: the
            global one).
        grad_clip: rescale each step's gradient to at most this global norm (0: never).
        lr_schedule: ``"constant"`` keeps ``lr``; ``"cosine"`` anneals it within each
            :meth:`train` call, from ``lr`` at its first step to ``lr * lr_final`` at its
            last (a BC run's one call; each round of an interactive run, restarted at
            ``lr``: the learner each round hands on is the end of an annealing, not a
            point of the step noise at full ``lr``).
        lr_final: the fraction of ``lr`` the cosine schedule ends at.
        progress: show a tqdm progress bar.
        loss_data: the loss's data hook; defaults to ``LossData.of(loss_module)``.
        device: where the learner trains: the loss module (the policy in it) is moved
            there before the optimizer is built, so its state lives there too, and every
            minibatch is gathered from the buffer's storage (host memory) and moved there.
            ``None`` trains where the loss module already is. Input normalizers are fitted
            on the host, so a run's statistics are the same on any device.
        stop_on_request: when the run is asked to stop
            (:func:`~torchrl_il.runs.stop_requested`: SIGTERM or SIGUSR1), write the
            checkpoint at the end of the current gradient step and raise
            :class:`~torchrl_il.runs.RunStopped`; :meth:`train` with ``start`` then
            continues from it. Needs ``checkpoint_path``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.objectives import BehaviorCloningLoss
        >>> from torchrl_il.policies import make_gaussian_policy
        >>> loss = BehaviorCloningLoss(make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,))))
        >>> demos = TensorDict({"observation": torch.randn(100, 3), "expert_action": torch.zeros(100, 1)}, [100])
        >>> trainer = BCTrainer(loss, make_replay_buffer(demos, loss, batch_size=32), progress=False)
        >>> sorted(trainer.train(10))
        ['train/action_error', 'train/loss_bc', 'train/updates_per_s', 'train/val_action_error', 'train/val_loss']
    """

    def __init__(
        self,
        loss_module: LossModule,
        buffer: TensorDictReplayBuffer,
        *,
        val_data: TensorDictBase | None = None,
        lr: float = 1e-3,
        val_every: int = 0,
        eval_every: int = 0,
        eval_fn: Callable[[], dict[str, float]] | None = None,
        logger: MetricLogger | None = None,
        checkpoint_path: str | Path | None = None,
        compile: bool = False,
        matmul_precision: Literal["float32", "bfloat16"] = "float32",
        generator: torch.Generator | None = None,
        grad_clip: float = 0.0,
        lr_schedule: Literal["constant", "cosine"] = "constant",
        lr_final: float = 0.0,
        progress: bool = True,
        loss_data: LossData | None = None,
        stop_on_request: bool = False,
        device: torch.device | str | None = None,
    ) -> None:
        if stop_on_request and checkpoint_path is None:
            raise ValueError("stop_on_request needs a checkpoint_path to save the trainer's state to")
        if not grad_clip >= 0:
            raise ValueError(f"grad_clip must be non-negative (0: no clipping), got {grad_clip}")
        if lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {lr_schedule!r}")
        if not 0 <= lr_final <= 1:
            raise ValueError(f"lr_final must be in [0, 1], got {lr_final}")
        self.lr = float(lr)
        self.lr_schedule = lr_schedule
        self.lr_final = float(lr_final)
        self.grad_clip = float(grad_clip)
        if matmul_precision not in ("float32", "bfloat16"):
            raise ValueError(
                f"matmul_precision must be 'float32' or 'bfloat16', got {matmul_precision!r}"
            )
        if len(buffer) == 0:
            raise ValueError("the replay buffer is empty; extend it with the training transitions first")
        if device is not None:
            loss_module.to(device)
        #: Where the learner trains and its minibatches go.
        self.device = torch.device(device) if device is not None else _device_of(loss_module)
        self.loss_module = loss_module
        self.loss_data = loss_data if loss_data is not None else LossData.of(loss_module)
        self.buffer = buffer
        self.sequence_length = self.loss_data.sequence_length
        self.slice_from = self.loss_data.slice_from
        self.batch_size = buffer.batch_size
        self.num_slices = None if self.sequence_length is None else self.batch_size // self.sequence_length
        in_keys = list(loss_module.in_keys)
        self._in_keys = in_keys
        self._episode_starts: torch.Tensor | None = None
        if self.sequence_length is not None:
            self._check_sequences()
        # The policy's input statistics come from the data it is trained on.
        self.refit_normalizers()
        if val_data is not None:
            val_data = self.loss_data.prepared(val_data)
        self.val_data = val_data.select(*in_keys, strict=False).to(self.device) if val_data is not None else None
        self.optimizer = torch.optim.Adam(loss_module.parameters(), lr=lr, fused=True)
        self.val_every = val_every
        self.eval_every = eval_every
        self.eval_fn = eval_fn
        self.logger = logger
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        self.progress = progress
        self.stop_on_request = stop_on_request
        self.step = 0
        #: Mean absolute error of the deterministic action on the validation data, at the
        #: last :meth:`validation_loss` (robust where a sharp likelihood makes the loss
        #: itself dominated by a few held-out transitions).
        self.val_action_error = math.nan
        self.matmul_precision = matmul_precision
        self.generator = generator
        # The storage's preallocated columns, all ``capacity`` rows of them (indexing
        # the storage would give the filled rows only): they stay valid when the
        # buffer is extended later, as the storage writes into them in place.
        stored = self.buffer.storage._storage
        batch_keys = [key for key in in_keys if key in stored.keys(True)]
        self._columns = [stored.get(key) for key in batch_keys]
        self._step = CompiledAdamStep(loss_module, self.optimizer, batch_keys, grad_clip=self.grad_clip,
                                      compile=compile and self.sequence_length is None,
                                      device=None if self.device == torch.device("cpu") else self.device)
        self._param_names = self._step.param_names
        self._params = self._step.params
        # What follows each optimizer step: a module that keeps state of its own weights
        # (the diffusion head's moving average) defines ``after_optimizer_step``.
        self._after_step = [module.after_optimizer_step for module in loss_module.modules()
                            if callable(getattr(module, "after_optimizer_step", None))]

    @property
    def capacity(self) -> int:
        """The most transitions the buffer holds."""
        return self.buffer.storage.max_size

    def _stored(self) -> TensorDictBase:
        """The buffer's transitions as plain tensors (a memory-mapped storage's included)."""
        return self.buffer.storage._storage[: len(self.buffer)].apply(lambda t: t.as_subclass(torch.Tensor))

    def refit_normalizers(self) -> None:
        """Fits the policy's input normalizers again, on every transition the buffer holds now."""
        self.loss_data.fit_normalizers(self._stored())

    def extend(self, data: TensorDictBase) -> None:
        """Adds transitions to the buffer, prepared for the loss (sampled from the next step on)."""
        if len(self.buffer) + data.shape[0] > self.capacity:
            raise ValueError(
                f"the buffer holds {len(self.buffer)} of {self.capacity} transitions; "
                f"{data.shape[0]} more do not fit (raise make_replay_buffer's room)"
            )
        self.buffer.extend(self.loss_data.prepared(data).select(*self._in_keys, strict=False))
        if self.sequence_length is not None:
            self._check_sequences()

    def _check_sequences(self) -> None:
        """Finds the episodes long enough for a slice; refuses data with none."""
        episode = self.buffer.storage._storage.get(keys.EPISODE)[: len(self.buffer)]
        _, lengths = torch.unique_consecutive(episode, return_counts=True)
        starts = lengths.cumsum(0) - lengths
        long_enough = lengths >= self.sequence_length
        if not bool(long_enough.any()):
            raise ValueError(
                f"no episode has backbone.sequence_length={self.sequence_length} steps "
                f"(the longest has {int(lengths.max())}); lower backbone.sequence_length"
            )
        self._episode_starts = starts[long_enough]

    def _sample_sequences(self) -> TensorDictBase:
        """``[num_slices, sequence_length]`` slices, each inside one episode."""
        length = self.sequence_length
        if self.slice_from == "random":
            return self.buffer.sample().reshape(self.num_slices, length).to(self.device)
        # Each slice is the first ``length`` steps of an episode drawn uniformly.
        pick = torch.randint(self._episode_starts.shape[0], (self.num_slices,), generator=self.generator)
        index = self._episode_starts[pick, None] + torch.arange(length)
        return self.buffer.storage[index.reshape(-1)].reshape(self.num_slices, length).to(self.device)

    def _update(self) -> dict[str, torch.Tensor]:
        out = self._gradient_step()
        for hook in self._after_step:
            hook()
        return out

    def _gradient_step(self) -> dict[str, torch.Tensor]:
        with matmul_precision(self.matmul_precision):
            if self.sequence_length is not None:
                out = self.loss_module(self._sample_sequences())
                loss = summed_loss(out)
            else:
                index = torch.randint(len(self.buffer), (self.batch_size,), generator=self.generator)
                if self.loss_module.training and self._step.fusable:
                    out = self._step.fused(index, self._columns)
                    if out is not None:
                        return out
                loss, out = self._step.compute_loss(index, self._columns)
            # What zero_grad(set_to_none=True) does, without its profiling wrapper,
            # which costs more than the rest of it at this step size.
            for group in self.optimizer.param_groups:
                for param in group["params"]:
                    param.grad = None
            loss.backward()
            if self.grad_clip:
                torch.nn.utils.clip_grad_norm_(self._params, self.grad_clip, foreach=True)
        self.optimizer.step()
        return out

    @torch.no_grad()
    def validation_loss(self, chunk: int = 8192) -> float:
        """Mean of the summed ``loss_*`` terms over the validation transitions."""
        if self.val_data is None or self.val_data.shape[0] == 0:
            return math.nan
        training = self.loss_module.training
        self.loss_module.eval()  # no training-only noise (input dropout) in validation
        try:
            if self.sequence_length is not None:
                return self._sequence_validation_loss()
            parts = [self.val_data[start : start + chunk] for start in range(0, self.val_data.shape[0], chunk)]
            return self._mean_over(parts, lambda part: part)
        finally:
            self.loss_module.train(training)

    def _sequence_validation_loss(self) -> float:
        """The validation loss of a recurrent policy: each held-out episode as one sequence."""
        episode = self.val_data.get(keys.EPISODE)
        _, counts = torch.unique_consecutive(episode, return_counts=True)
        return self._mean_over(self.val_data.split(counts.tolist()), lambda part: part.unsqueeze(0))

    def _mean_over(self, parts, shape) -> float:
        """The summed ``loss_*`` terms averaged over the transitions of ``parts``; the mean
        ``action_error`` goes to :attr:`val_action_error`."""
        total = error = 0.0
        count = 0
        for part in parts:
            out = self.loss_module(shape(part))
            total += sum(v for k, v in out.items() if k.startswith("loss_")).item() * part.shape[0]
            error += out["action_error"].item() * part.shape[0]
            count += part.shape[0]
        self.val_action_error = error / count
        return total / count

    def train(self, steps: int, *, start: int = 0) -> dict[str, float]:
        """Runs ``steps`` gradient steps; returns the last training and validation metrics.

        Args:
            steps: the gradient steps of the training.
            start: how many of them were made before (a training resumed from the
                checkpoint it wrote when asked to stop): steps ``start`` to ``steps``
                run, on the learning-rate schedule of the whole training.

        Raises:
            DivergenceError: a loss term, gradient or parameter became non-finite; the
                message names the gradient step and the loss term. Nothing is saved.
            RunStopped: (with ``stop_on_request``) the run was asked to stop; the
                checkpoint holds the state after the last gradient step.
        """
        if steps < 0:
            raise ValueError(f"steps must be non-negative, got {steps}")
        if not 0 <= start <= steps:
            raise ValueError(f"start must be in [0, steps={steps}], got {start}")
        metrics: dict[str, float] = {}
        first = start
        began = time.perf_counter()
        bar = tqdm(total=steps, initial=first, desc="bc", disable=not self.progress, leave=False)
        running = None
        # The loss terms of the steps since the last check: references kept, checked
        # every 100 steps and before anything reads the weights, so that no step waits
        # on a host sync.
        recent: list[torch.Tensor] = []
        terms: list[str] | None = None
        for i in range(first, steps):
            if self.lr_schedule == "cosine":
                self._set_lr(self.lr * (self.lr_final + (1 - self.lr_final) * 0.5 * (1 + math.cos(math.pi * i / steps))))
            out = self._update()
            self.step += 1
            if terms is None:
                terms = [k for k in out.keys() if k.startswith("loss_")]
            recent.extend([out[k].detach() for k in terms])
            bar.update(1)
            if self.step % 100 == 0 or self.step == steps:
                self._check_finite(recent, terms)
                loss = out["loss_bc"].item()
                running = loss if running is None else 0.9 * running + 0.1 * loss
                bar.set_postfix(loss=f"{running:.3f}")
                metrics = {
                    "train/loss_bc": loss,
                    "train/action_error": out["action_error"].item(),
                    "train/updates_per_s": (i + 1 - first) / (time.perf_counter() - began),
                }
                self._log(metrics)
            if self.val_every and self.step % self.val_every == 0:
                self._check_finite(recent, terms)
                self._log({"train/val_loss": self.validation_loss()})
            if self.eval_every and self.eval_fn is not None and self.step % self.eval_every == 0:
                self._check_finite(recent, terms)
                self._log(self.eval_fn())
            if self.stop_on_request and i + 1 < steps and stop_requested() is not None:
                bar.close()
                self._check_finite(recent, terms)
                self.save(self.checkpoint_path)
                raise RunStopped(stop_requested(), f"gradient step {self.step} of {steps}, "
                                                   f"checkpoint {self.checkpoint_path}")
        bar.close()
        self._check_finite(recent, terms)
        metrics["train/val_loss"] = self.validation_loss()
        metrics["train/val_action_error"] = self.val_action_error
        self._log({"train/val_loss": metrics["train/val_loss"], "train/val_action_error": self.val_action_error})
        if self.checkpoint_path is not None:
            self.save(self.checkpoint_path)
        return metrics

    def _set_lr(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def _divergence_hint(self) -> str:
        return f"(train.lr={self.lr} may be too high)"

    def _nonfinite_parameter(self) -> str | None:
        """The name of the first parameter holding a NaN or inf, or ``None``."""
        if not self._params:
            return None
        finite = torch.stack([torch.isfinite(param).all() for param in self._params])
        if bool(finite.all()):
            return None
        return self._param_names[int((~finite).nonzero()[0, 0])].removeprefix("module.")

    def _check_finite(self, recent: list[torch.Tensor], terms: list[str] | None) -> None:
        """Raises :class:`DivergenceError` if a loss term of the ``recent`` steps (the
        flattened ``[steps, terms]`` values since the last check, emptied here) or a
        parameter is not finite.

        A step's loss is computed before its update, so a bad update shows in the next
        step's loss, or in the parameters when it is the last step.
        """
        if recent:
            values = torch.stack(recent).view(-1, len(terms))
            recent.clear()
            finite = torch.isfinite(values)
            if not bool(finite.all()):
                row, col = (int(i) for i in (~finite).nonzero()[0])
                step = self.step - values.shape[0] + 1 + row
                raise DivergenceError(
                    f"training diverged at gradient step {step}: {terms[col]} is "
                    f"{nonfinite_value(values[row, col].item())} {self._divergence_hint()}"
                )
        name = self._nonfinite_parameter()
        if name is not None:
            raise DivergenceError(
                f"training diverged by gradient step {self.step}: parameter {name} is not finite "
                f"(a non-finite gradient) {self._divergence_hint()}"
            )

    def _log(self, metrics: dict[str, float]) -> None:
        if self.logger is not None:
            self.logger.log(metrics, step=self.step)

    def state_dict(self) -> dict:
        """Plain tensors and numbers only, so ``torch.load(weights_only=True)`` reads it.

        ``"rng_state"`` is the state of the generator the minibatch indices are drawn
        from (:attr:`generator`, else torch's global one), for a training that resumes.

        Raises:
            DivergenceError: a parameter is not finite (so that no checkpoint of NaN
                weights replaces the last good one).
        """
        name = self._nonfinite_parameter()
        if name is not None:
            raise DivergenceError(
                f"parameter {name} is not finite at gradient step {self.step}; the trainer's state "
                f"is not saved {self._divergence_hint()}"
            )
        return {
            "policy": self.loss_module.actor_network.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "step": self.step,
            "rng_state": self.generator.get_state() if self.generator is not None else torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict, *, rng: bool = False) -> None:
        """Loads :meth:`state_dict`; with ``rng``, the minibatch generator's state too (a
        training that continues where it stopped draws the batches it would have drawn)."""
        self.loss_module.actor_network.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        if rng and "rng_state" in state:
            if self.generator is not None:
                self.generator.set_state(state["rng_state"])
            else:
                torch.set_rng_state(state["rng_state"])

    def save(self, path: str | Path) -> Path:
        """Writes the checkpoint (:func:`~torchrl_il.trainers.checkpoint.save_checkpoint`): the
        state dicts of :meth:`state_dict` and ``NAME.json``; refuses non-finite parameters."""
        metadata = {"kind": "bc", "lr": self.lr, "batch_size": self.batch_size,
                    "transitions": len(self.buffer)}
        return save_checkpoint(path, self.state_dict(), step=self.step, metadata=metadata)
