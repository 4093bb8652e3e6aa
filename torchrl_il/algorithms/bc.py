"""The behavioral cloning trainer: minibatch gradient steps on a fixed dataset."""

from __future__ import annotations

import contextlib
import logging
import math
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.objectives import LossModule
from tqdm.auto import tqdm

from torchrl_il import keys
from torchrl_il.io import atomic_torch_save
from torchrl_il.policies.networks import fit_input_normalizers
from torchrl_il.loggers import MetricLogger
from torchrl_il.runs import DivergenceError, nonfinite_value

__all__ = ["BCTrainer", "matmul_precision"]


class _Called(torch.nn.Module):
    """Holds a loss module as a child, so that its parameters can be swapped by name
    (``LossModule`` overrides ``named_parameters`` in a way the swapping cannot use)."""

    def __init__(self, module: torch.nn.Module) -> None:
        super().__init__()
        self.module = module

log = logging.getLogger(__name__)


@contextlib.contextmanager
def matmul_precision(precision: Literal["float32", "bfloat16"]) -> Iterator[None]:
    """Within the block, oneDNN computes float32 matrix products in bfloat16 (``"bfloat16"``)
    or at full precision (``"float32"``, a no-op)."""
    if precision == "float32":
        yield
        return
    matmul = torch.backends.mkldnn.matmul
    previous = matmul.fp32_precision
    matmul.fp32_precision = "bf16"
    try:
        yield
    finally:
        matmul.fp32_precision = previous


class BCTrainer:
    """Trains a policy by minimizing a BC loss over minibatches of a dataset.

    The trainer owns the optimizer and the loop; the loss module owns the loss.
    Minibatches are drawn uniformly, with replacement, from a TorchRL replay buffer
    holding the training transitions. A step costs well under a millisecond for the
    usual MLP policies, so the loop keeps per-step overhead low: indices are drawn
    with ``torch.randint`` and gathered straight from the buffer's preallocated
    storage (the buffer's own ``sample`` costs about as much as a forward pass), and
    ``compile=True`` compiles the whole step as one graph over plain tensors: the
    gathering, the loss, its gradient (``torch.func.grad`` over
    ``torch.func.functional_call``) and the Adam update, written into the
    optimizer's own state so that checkpoints are those of ``torch.optim.Adam``.

    Args:
        loss_module: a loss whose ``"loss_*"`` outputs are summed and minimized.
        train_data: flat TensorDict of training transitions.

    Keyword Args:
        val_data: held-out transitions (whole episodes) for the validation loss.
        batch_size: transitions per gradient step.
        lr: Adam learning rate.
        val_every: validation period, in gradient steps (0: only at the end).
        eval_every: period of ``eval_fn`` calls, in gradient steps (0: never).
        eval_fn: returns ``eval/`` metrics for the current policy.
        logger: where metrics go.
        checkpoint_path: where to write the final checkpoint (a plain state dict).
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
        progress: show a tqdm progress bar.
        capacity: the most transitions the buffer will hold; more can be added with
            :meth:`extend` (DAgger's aggregation). Defaults to ``len(train_data)``.
        storage_dir: keep the buffer in memory-mapped files in this folder
            (``LazyMemmapStorage``) rather than in memory.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.objectives import BehaviorCloningLoss
        >>> from torchrl_il.policies import make_gaussian_policy
        >>> policy = make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,)))
        >>> demos = TensorDict({"observation": torch.randn(64, 3), "expert_action": torch.zeros(64, 1)}, [64])
        >>> trainer = BCTrainer(BehaviorCloningLoss(policy), demos, batch_size=16, progress=False)
        >>> sorted(trainer.train(20))[:2]
        ['train/action_error', 'train/loss_bc']
    """

    def __init__(
        self,
        loss_module: LossModule,
        train_data: TensorDictBase,
        *,
        val_data: TensorDictBase | None = None,
        batch_size: int = 256,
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
        progress: bool = True,
        capacity: int | None = None,
        storage_dir: str | Path | None = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        if not grad_clip >= 0:
            raise ValueError(f"grad_clip must be non-negative (0: no clipping), got {grad_clip}")
        self.grad_clip = float(grad_clip)
        if matmul_precision not in ("float32", "bfloat16"):
            raise ValueError(
                f"matmul_precision must be 'float32' or 'bfloat16', got {matmul_precision!r}"
            )
        self.loss_module = loss_module
        capacity = train_data.shape[0] if capacity is None else capacity
        if capacity < train_data.shape[0]:
            raise ValueError(f"capacity {capacity} is below the {train_data.shape[0]} training transitions")
        storage = (
            LazyMemmapStorage(capacity, scratch_dir=storage_dir, existsok=True)
            if storage_dir is not None
            else LazyTensorStorage(capacity)
        )
        # A loss may add entries its policy reads (a backbone's history window, the
        # previous action) and train on sequences (a recurrent backbone).
        self._prepare = getattr(loss_module, "prepare", None)
        self.sequence_length = getattr(loss_module, "sequence_length", None)
        self.slice_from = getattr(loss_module, "slice_from", None)
        train_data = self._prepared(train_data)
        self.num_slices = None
        sampler = None
        if self.sequence_length is not None:
            self.num_slices = max(1, batch_size // self.sequence_length)
            if self.slice_from == "random":
                sampler = SliceSampler(slice_len=self.sequence_length, traj_key=keys.EPISODE, strict_length=True)
        self.buffer = TensorDictReplayBuffer(
            storage=storage,
            batch_size=batch_size if self.num_slices is None else self.num_slices * self.sequence_length,
            **({"sampler": sampler} if sampler is not None else {}),
        )
        self.capacity = capacity
        in_keys = list(loss_module.in_keys)
        self._in_keys = in_keys
        self.buffer.extend(train_data.select(*in_keys, strict=False))
        self._episode_starts: torch.Tensor | None = None
        if self.sequence_length is not None:
            self._check_sequences()
        # The policy's input statistics come from the data it is trained on.
        fit = getattr(loss_module, "fit_normalizers", None)
        if fit is not None:
            fit(train_data)
        else:
            fit_input_normalizers(loss_module.actor_network, train_data.get(keys.OBSERVATION))
        if val_data is not None:
            val_data = self._prepared(val_data)
        self.val_data = val_data.select(*in_keys, strict=False) if val_data is not None else None
        self.optimizer = torch.optim.Adam(loss_module.parameters(), lr=lr, fused=True)
        self.val_every = val_every
        self.eval_every = eval_every
        self.eval_fn = eval_fn
        self.logger = logger
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        self.progress = progress
        self.step = 0
        #: Mean absolute error of the deterministic action on the validation data, at the
        #: last :meth:`validation_loss` (robust where a sharp likelihood makes the loss
        #: itself dominated by a few held-out transitions).
        self.val_action_error = math.nan
        self.batch_size = batch_size
        self.matmul_precision = matmul_precision
        self.generator = generator
        # The storage's preallocated columns, all ``capacity`` rows of them (indexing
        # the storage would give the filled rows only): they stay valid when the
        # buffer is extended later, as the storage writes into them in place.
        stored = self.buffer.storage._storage
        self._batch_keys = [key for key in in_keys if key in stored.keys(True)]
        self._columns = [stored.get(key) for key in self._batch_keys]
        self._compiled = None
        if compile and self.sequence_length is None:
            # Guards on the modules' attributes would cost more than the step; the
            # step runs only in training mode (see ``_update``), and parameters and
            # buffers are read afresh on every call.
            options = {"guard_filter_fn": torch.compiler.skip_guard_on_all_nn_modules_unsafe}
            self._compiled = torch.compile(self._fused_step, dynamic=False, fullgraph=True, options=options)
        self._compiled_once = False
        self._compiled_loss = None
        self._compiled_loss_once = False
        self._module = _Called(loss_module)
        named = list(self._module.named_parameters())
        self._param_names = [name for name, _ in named]
        self._params = [param for _, param in named]
        self._adam_cache: tuple[list[torch.Tensor], ...] | None = None

    def extend(self, data: TensorDictBase) -> None:
        """Adds transitions to the training set (they are sampled from the next step on)."""
        if len(self.buffer) + data.shape[0] > self.capacity:
            raise ValueError(
                f"the buffer holds {len(self.buffer)} of {self.capacity} transitions; "
                f"{data.shape[0]} more do not fit (raise the capacity)"
            )
        self.buffer.extend(self._prepared(data).select(*self._in_keys, strict=False))
        if self.sequence_length is not None:
            self._check_sequences()

    def _prepared(self, data: TensorDictBase) -> TensorDictBase:
        return self._prepare(data) if self._prepare is not None else data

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
            return self.buffer.sample().reshape(self.num_slices, length)
        # Each slice is the first ``length`` steps of an episode drawn uniformly.
        pick = torch.randint(self._episode_starts.shape[0], (self.num_slices,), generator=self.generator)
        index = self._episode_starts[pick, None] + torch.arange(length)
        return self.buffer.storage[index.reshape(-1)].reshape(self.num_slices, length)

    def _loss_terms(
        self, index: torch.Tensor, *columns: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Gathers the minibatch ``index`` and returns the summed loss and all outputs."""
        batch = TensorDict(batch_size=index.shape)
        for key, column in zip(self._batch_keys, columns):
            batch.set(key, column[index])
        out = self.loss_module(batch)
        loss = sum(v for k, v in out.items() if k.startswith("loss_"))
        return loss, dict(out.items())

    def _fused_step(
        self,
        params: list[torch.Tensor],
        exp_avgs: list[torch.Tensor],
        exp_avg_sqs: list[torch.Tensor],
        steps: list[torch.Tensor],
        index: torch.Tensor,
        columns: list[torch.Tensor],
    ) -> dict[str, torch.Tensor]:
        """One Adam step on the loss of minibatch ``index``, in place; returns the outputs.

        The update is ``torch.optim.Adam``'s (no weight decay, no amsgrad), on the
        optimizer's own state tensors.
        """
        group = self.optimizer.param_groups[0]
        lr, (beta1, beta2), eps = group["lr"], group["betas"], group["eps"]

        # torch.func.functional_call over the same wrapper fails to compile here (the
        # Gaussian and deterministic heads' step then falls back); swapping the
        # parameters in with the helper functional_call itself uses compiles.
        def loss_of(values: list[torch.Tensor]):
            with torch.nn.utils.stateless._reparametrize_module(
                self._module, dict(zip(self._param_names, values))
            ):
                loss, out = self._loss_terms(index, *columns)
            return loss, {k: v.detach() for k, v in out.items()}

        grads, out = torch.func.grad(loss_of, has_aux=True)(params)
        if self.grad_clip:
            norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
            factor = (self.grad_clip / (norm + 1e-6)).clamp(max=1.0)
            grads = [g * factor for g in grads]
        for param, grad, exp_avg, exp_avg_sq, step in zip(params, grads, exp_avgs, exp_avg_sqs, steps):
            step.add_(1)
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            bias_correction1 = 1 - beta1**step
            bias_correction2 = 1 - beta2**step
            denom = exp_avg_sq.sqrt() / bias_correction2.sqrt() + eps
            param.sub_(lr / bias_correction1 * exp_avg / denom)
        return out

    def _adam_state(self) -> tuple[list[torch.Tensor], ...]:
        """The parameters (detached aliases) and Adam's state tensors, created as Adam would.

        Cached: rebuilt only when the optimizer's state was replaced (a checkpoint load).
        """
        cached = self._adam_cache
        state = self.optimizer.state
        first = state.get(self._params[0]) if self._params else None
        if cached is not None and first is not None and first["exp_avg"] is cached[1][0]:
            return cached
        for param in self._params:
            if not state[param]:
                state[param] = {
                    "step": torch.tensor(0.0),
                    "exp_avg": torch.zeros_like(param, memory_format=torch.preserve_format),
                    "exp_avg_sq": torch.zeros_like(param, memory_format=torch.preserve_format),
                }
        self._adam_cache = (
            [param.detach() for param in self._params],
            [state[param]["exp_avg"] for param in self._params],
            [state[param]["exp_avg_sq"] for param in self._params],
            [state[param]["step"] for param in self._params],
        )
        return self._adam_cache

    def _fused_update(self, index: torch.Tensor) -> dict[str, torch.Tensor] | None:
        """The compiled whole step, or ``None`` where it cannot compile (after a warning:
        the loss alone is compiled instead, as for a loss that needs autograd inside)."""
        try:
            with torch.no_grad():
                out = self._compiled(*self._adam_state(), index, self._columns)
        except Exception as err:  # noqa: BLE001 - any compiler failure falls back
            if self._compiled_once:
                raise
            warnings.warn(
                f"torch.compile failed on the whole step ({type(err).__name__}: "
                f"{str(err).splitlines()[0]}); compiling the loss alone",
                stacklevel=3,
            )
            self._compiled = None
            self._compiled_loss = torch.compile(self._loss_terms, dynamic=False)
            return None
        self._compiled_once = True
        return out

    def _compute_loss(self, index: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if self._compiled_loss is not None:
            try:
                result = self._compiled_loss(index, *self._columns)
            except Exception as err:  # noqa: BLE001 - any compiler failure falls back
                if self._compiled_loss_once:
                    raise
                warnings.warn(
                    f"torch.compile failed ({type(err).__name__}: {str(err).splitlines()[0]}); "
                    "training eagerly",
                    stacklevel=3,
                )
                self._compiled_loss = None
            else:
                self._compiled_loss_once = True
                return result
        return self._loss_terms(index, *self._columns)

    def _update(self) -> dict[str, torch.Tensor]:
        with matmul_precision(self.matmul_precision):
            if self.sequence_length is not None:
                out = self.loss_module(self._sample_sequences())
                loss = sum(v for k, v in out.items() if k.startswith("loss_"))
            else:
                index = torch.randint(len(self.buffer), (self.batch_size,), generator=self.generator)
                if self._compiled is not None and self.loss_module.training and self._plain_adam():
                    out = self._fused_update(index)
                    if out is not None:
                        return out
                loss, out = self._compute_loss(index)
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

    def _plain_adam(self) -> bool:
        """Whether the optimizer is the one :meth:`_fused_step` reproduces."""
        groups = self.optimizer.param_groups
        group = groups[0]
        return (
            len(groups) == 1
            and not group["weight_decay"]
            and not group["amsgrad"]
            and not group["maximize"]
            and not isinstance(group["lr"], torch.Tensor)
        )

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

    def train(self, steps: int) -> dict[str, float]:
        """Runs ``steps`` gradient steps; returns the last training and validation metrics.

        Raises:
            DivergenceError: a loss term, gradient or parameter became non-finite; the
                message names the gradient step and the loss term. Nothing is saved.
        """
        if steps < 0:
            raise ValueError(f"steps must be non-negative, got {steps}")
        metrics: dict[str, float] = {}
        start = time.perf_counter()
        bar = tqdm(total=steps, desc="bc", disable=not self.progress, leave=False)
        running = None
        # The loss terms of the steps since the last check: references kept, checked
        # every 100 steps and before anything reads the weights, so that no step waits
        # on a host sync.
        recent: list[torch.Tensor] = []
        terms: list[str] | None = None
        for _ in range(steps):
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
                    "train/updates_per_s": self.step / (time.perf_counter() - start),
                }
                self._log(metrics)
            if self.val_every and self.step % self.val_every == 0:
                self._check_finite(recent, terms)
                self._log({"train/val_loss": self.validation_loss()})
            if self.eval_every and self.eval_fn is not None and self.step % self.eval_every == 0:
                self._check_finite(recent, terms)
                self._log(self.eval_fn())
        bar.close()
        self._check_finite(recent, terms)
        metrics["train/val_loss"] = self.validation_loss()
        metrics["train/val_action_error"] = self.val_action_error
        self._log({"train/val_loss": metrics["train/val_loss"], "train/val_action_error": self.val_action_error})
        if self.checkpoint_path is not None:
            self.save(self.checkpoint_path)
        return metrics

    def _divergence_hint(self) -> str:
        return f"(train.lr={self.optimizer.param_groups[0]['lr']} may be too high)"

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
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss_module.actor_network.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])

    def save(self, path: str | Path) -> Path:
        """Writes the checkpoint atomically; refuses non-finite parameters (see :meth:`state_dict`)."""
        return atomic_torch_save(self.state_dict(), path)
