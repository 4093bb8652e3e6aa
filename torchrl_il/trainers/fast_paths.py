"""The fast paths of training: each computes what a named TorchRL or PyTorch piece computes, cheaper.

A BC gradient step on the usual MLP policies costs well under a millisecond, so the
per-step overhead of the general pieces (TensorDict copies, distribution objects, the
optimizer's dispatch) would dominate it. Each fast path below is equal to the piece it
stands in for, and is tested against it (``tests/trainers/test_fast_paths.py``):

- :class:`CompiledAdamStep`: the whole gradient step as one ``torch.compile`` graph
  (the minibatch gathered from the replay buffer's storage, the loss, its gradient by
  ``torch.func.grad`` and the update), equal to ``loss.backward()`` followed by
  ``torch.optim.Adam.step`` and written into that optimizer's own state tensors, so that
  a checkpoint is the same ``torch.optim.Adam`` state either way.
- :class:`~torchrl_il.trainers.sac_step.CompiledSACStep`: the whole SAC update (both
  critics, the actor, the temperature, Adam and the target networks) as one graph, equal
  to ``SACLoss`` with ``torch.optim.Adam`` and ``SoftUpdate``, in its own module.
- :func:`tanh_normal_log_prob`: the closed form of
  ``torchrl.modules.TanhNormal(loc, scale, low=..., high=...).log_prob``, used by
  :class:`~torchrl_il.objectives.BehaviorCloningLoss` for a plain ``params -> TanhNormal``
  actor (:func:`tanh_normal_parts` tells which actors are).
- :func:`deterministic_action_fn`: the mode of such an actor (``TanhNormal``'s
  ``deterministic_sample``) as a function of the observation tensor, used by the
  expert/learner mixture.

The batched environment, the fast path of TorchRL's ``SerialEnv`` over
``DMControlEnv``, stays with the environments
(:class:`torchrl_il.envs.BatchedDMControlEnv`, tested against ``SerialEnv``).
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Literal

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_il.cache import cache_dir
from torchrl_il.policies.gaussian import tanh_normal_parts
from torchrl_il.objectives.bc import tanh_normal_log_prob
from torchrl_il.policies.mode_function import deterministic_action_fn

__all__ = [
    "CompiledAdamStep",
    "LossParameterHolder",
    "adam_state_tensors",
    "adam_update_",
    "deterministic_action_fn",
    "is_plain_adam",
    "matmul_precision",
    "persistent_compile_cache",
    "summed_loss",
    "tanh_normal_parts",
    "tanh_normal_log_prob",
]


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


class LossParameterHolder(torch.nn.Module):
    """Holds a loss module as its child ``module``, so that its parameters can be swapped by name.

    ``LossModule`` overrides ``named_parameters`` in a way that
    ``torch.nn.utils.stateless`` cannot swap through; this plain parent names them
    ``module.<name>`` as any ``nn.Module`` does.

    Example:
        >>> import torch
        >>> holder = LossParameterHolder(torch.nn.Linear(2, 1))
        >>> [name for name, _ in holder.named_parameters()]
        ['module.weight', 'module.bias']
    """

    def __init__(self, module: torch.nn.Module) -> None:
        super().__init__()
        self.module = module


def summed_loss(out: TensorDict) -> torch.Tensor:
    """The sum of a loss module's differentiable ``"loss_*"`` outputs."""
    return sum(v for k, v in out.items() if k.startswith("loss_"))


def is_plain_adam(optimizer: torch.optim.Optimizer) -> bool:
    """Whether ``optimizer`` is the ``torch.optim.Adam`` that :func:`adam_update_` reproduces:
    one parameter group, no weight decay, no amsgrad, no maximize, a float learning rate."""
    groups = optimizer.param_groups
    group = groups[0]
    return (
        isinstance(optimizer, torch.optim.Adam)
        and len(groups) == 1
        and not group["weight_decay"]
        and not group["amsgrad"]
        and not group["maximize"]
        and not isinstance(group["lr"], torch.Tensor)
    )


def adam_update_(
    params: Sequence[torch.Tensor],
    grads: Sequence[torch.Tensor],
    exp_avgs: Sequence[torch.Tensor],
    exp_avg_sqs: Sequence[torch.Tensor],
    steps: Sequence[torch.Tensor],
    *,
    lr: float,
    betas: tuple[float, float],
    eps: float,
) -> None:
    """``torch.optim.Adam``'s update (no weight decay, no amsgrad), in place on its state tensors.

    Args:
        params: the parameters (detached aliases), updated in place.
        grads: their gradients.
        exp_avgs, exp_avg_sqs, steps: the optimizer's ``exp_avg``, ``exp_avg_sq`` and
            ``step`` state of each parameter, updated in place.
        lr, betas, eps: the parameter group's settings.

    Example:
        >>> import torch
        >>> p, g = torch.zeros(2), torch.ones(2)
        >>> adam_update_([p], [g], [torch.zeros(2)], [torch.zeros(2)], [torch.tensor(0.0)],
        ...              lr=0.1, betas=(0.9, 0.999), eps=1e-8)
        >>> p
        tensor([-0.1000, -0.1000])
    """
    beta1, beta2 = betas
    for param, grad, exp_avg, exp_avg_sq, step in zip(params, grads, exp_avgs, exp_avg_sqs, steps):
        step.add_(1)
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        bias_correction1 = 1 - beta1**step
        bias_correction2 = 1 - beta2**step
        denom = exp_avg_sq.sqrt() / bias_correction2.sqrt() + eps
        param.sub_(lr / bias_correction1 * exp_avg / denom)


def adam_state_tensors(
    optimizer: torch.optim.Optimizer,
    params: Sequence[torch.Tensor],
    cached: tuple[list[torch.Tensor], ...] | None = None,
) -> tuple[list[torch.Tensor], ...]:
    """``params`` (detached aliases) and ``optimizer``'s ``exp_avg``, ``exp_avg_sq`` and ``step``
    tensors of each, created as ``torch.optim.Adam`` creates them on its first step.

    ``cached`` (what an earlier call returned) is returned as it is unless the optimizer's
    state was replaced since (a checkpoint load), so that a compiled step reads the
    optimizer's own tensors.
    """
    state = optimizer.state
    first = state.get(params[0]) if params else None
    if cached is not None and first is not None and first["exp_avg"] is cached[1][0]:
        return cached
    for param in params:
        if not state[param]:
            state[param] = {
                "step": torch.tensor(0.0),
                "exp_avg": torch.zeros_like(param, memory_format=torch.preserve_format),
                "exp_avg_sq": torch.zeros_like(param, memory_format=torch.preserve_format),
            }
    return (
        [param.detach() for param in params],
        [state[param]["exp_avg"] for param in params],
        [state[param]["exp_avg_sq"] for param in params],
        [state[param]["step"] for param in params],
    )


def persistent_compile_cache() -> None:
    """Keeps torch's compile caches in the library's cache folder, across runs and reboots.

    Inductor's FX graph cache and AOTAutograd's cache are on by default, in a folder
    under the system's temporary directory; pointing ``TORCHINDUCTOR_CACHE_DIR`` at
    ``<cache folder>/inductor`` (:mod:`torchrl_il.cache`) keeps them where the
    library's other caches are. A folder the user chose is left alone, and with
    ``TORCHRL_IL_CACHE=off`` torch keeps its default.
    """
    if "TORCHINDUCTOR_CACHE_DIR" in os.environ:
        return
    folder = cache_dir("inductor")
    if folder is not None:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(folder)


class CompiledAdamStep:
    """One gradient step of ``loss_module`` under ``optimizer`` as a single compiled graph.

    The fast path of ``loss.backward(); optimizer.step()`` with ``torch.optim.Adam``: the
    minibatch is gathered from the replay buffer's preallocated storage columns by index,
    the loss's gradient is taken with ``torch.func.grad`` over the loss module with its
    parameters swapped in, the gradient is optionally rescaled to a global norm, and Adam's
    update (:func:`adam_update_`) is written into the optimizer's own ``exp_avg``,
    ``exp_avg_sq`` and ``step`` tensors. Where the graph cannot be compiled (a loss that
    needs autograd inside itself, as SVGD's score), the first call warns and the loss
    alone is compiled instead (:meth:`loss_terms`), for the eager optimizer.

    Args:
        loss_module: the loss; its ``"loss_*"`` outputs are summed.
        optimizer: a ``torch.optim.Adam`` over ``loss_module``'s parameters (see
            :func:`is_plain_adam`; call :meth:`fused` only when it holds).
        batch_keys: the entries of a minibatch, in the order of ``columns``.

    Keyword Args:
        grad_clip: rescale the gradient to at most this global norm (0: never).
        compile: compile the whole step; ``False`` compiles nothing (only
            :meth:`loss_terms` is then used, eagerly).
        device: where the minibatch goes once gathered (the loss module's device);
            ``None`` leaves it on the columns' device.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.objectives import BehaviorCloningLoss
        >>> from torchrl_il.policies import make_gaussian_policy
        >>> loss = BehaviorCloningLoss(make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,))))
        >>> optimizer = torch.optim.Adam(loss.parameters())
        >>> step = CompiledAdamStep(loss, optimizer, ["expert_action", "observation"], compile=False)
        >>> columns = [torch.rand(8, 1) * 2 - 1, torch.randn(8, 3)]
        >>> loss_value, out = step.loss_terms(torch.arange(4), *columns)
        >>> sorted(out)
        ['action_error', 'loss_bc']
    """

    def __init__(
        self,
        loss_module: LossModule,
        optimizer: torch.optim.Optimizer,
        batch_keys: Sequence[NestedKey],
        *,
        grad_clip: float = 0.0,
        compile: bool = True,
        device: torch.device | str | None = None,
    ) -> None:
        self.loss_module = loss_module
        self.device = None if device is None else torch.device(device)
        self.optimizer = optimizer
        self.batch_keys = list(batch_keys)
        self.grad_clip = float(grad_clip)
        self.holder = LossParameterHolder(loss_module)
        named = list(self.holder.named_parameters())
        self.param_names = [name for name, _ in named]
        self.params = [param for _, param in named]
        self._adam_cache: tuple[list[torch.Tensor], ...] | None = None
        self._compiled: Callable | None = None
        if compile:
            persistent_compile_cache()
            # Guards on the modules' attributes would cost more than the step; the step
            # runs only in training mode (the caller checks), and parameters and buffers
            # are read afresh on every call.
            options = {"guard_filter_fn": torch.compiler.skip_guard_on_all_nn_modules_unsafe}
            self._compiled = torch.compile(self._fused_step, dynamic=False, fullgraph=True, options=options)
        self._compiled_once = False
        self._compiled_loss: Callable | None = None
        self._compiled_loss_once = False

    @property
    def fusable(self) -> bool:
        """Whether :meth:`fused` may be called: compiled, not fallen back, plain Adam."""
        return self._compiled is not None and is_plain_adam(self.optimizer)

    def loss_terms(self, index: torch.Tensor, *columns: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Gathers the minibatch ``index`` and returns the summed loss and all outputs."""
        batch = TensorDict(batch_size=index.shape)
        for key, column in zip(self.batch_keys, columns):
            batch.set(key, column[index])
        if self.device is not None:
            # The storage stays in host memory (memory-mapped where the run keeps it on disk);
            # only the drawn rows travel.
            batch = batch.to(self.device, non_blocking=True)
        out = self.loss_module(batch)
        return summed_loss(out), dict(out.items())

    def _fused_step(
        self,
        params: list[torch.Tensor],
        exp_avgs: list[torch.Tensor],
        exp_avg_sqs: list[torch.Tensor],
        steps: list[torch.Tensor],
        index: torch.Tensor,
        columns: list[torch.Tensor],
    ) -> dict[str, torch.Tensor]:
        """One Adam step on the loss of minibatch ``index``, in place; returns the outputs."""
        group = self.optimizer.param_groups[0]

        # torch.func.functional_call over the same holder fails to compile here (the
        # Gaussian and deterministic heads' step then falls back); swapping the
        # parameters in with the helper functional_call itself uses compiles.
        def loss_of(values: list[torch.Tensor]):
            with torch.nn.utils.stateless._reparametrize_module(
                self.holder, dict(zip(self.param_names, values))
            ):
                loss, out = self.loss_terms(index, *columns)
            return loss, {k: v.detach() for k, v in out.items()}

        grads, out = torch.func.grad(loss_of, has_aux=True)(params)
        if self.grad_clip:
            norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
            factor = (self.grad_clip / (norm + 1e-6)).clamp(max=1.0)
            grads = [g * factor for g in grads]
        adam_update_(params, grads, exp_avgs, exp_avg_sqs, steps,
                     lr=group["lr"], betas=group["betas"], eps=group["eps"])
        return out

    def adam_state(self) -> tuple[list[torch.Tensor], ...]:
        """The parameters (detached aliases) and Adam's state tensors (:func:`adam_state_tensors`)."""
        self._adam_cache = adam_state_tensors(self.optimizer, self.params, self._adam_cache)
        return self._adam_cache

    def fused(self, index: torch.Tensor, columns: list[torch.Tensor]) -> dict[str, torch.Tensor] | None:
        """The compiled whole step, or ``None`` where it cannot compile (after a warning:
        the loss alone is compiled instead, as for a loss that needs autograd inside)."""
        try:
            with torch.no_grad():
                out = self._compiled(*self.adam_state(), index, columns)
        except Exception as err:  # noqa: BLE001 - any compiler failure falls back
            if self._compiled_once:
                raise
            warnings.warn(
                f"torch.compile failed on the whole step ({type(err).__name__}: "
                f"{str(err).splitlines()[0]}); compiling the loss alone",
                stacklevel=3,
            )
            self._compiled = None
            self._compiled_loss = torch.compile(self.loss_terms, dynamic=False)
            return None
        self._compiled_once = True
        return out

    def compute_loss(self, index: torch.Tensor, columns: list[torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """The summed loss and outputs of minibatch ``index``: compiled where :meth:`fused` fell back."""
        if self._compiled_loss is not None:
            try:
                result = self._compiled_loss(index, *columns)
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
        return self.loss_terms(index, *columns)
