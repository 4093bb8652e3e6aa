"""An ensemble of policy heads: acts with their mean, reports their spread.

The spread of independently initialized heads trained on the same data is small
where the data is and grows away from it, which is what the uncertainty gate of
expert-gated DAgger reads (EnsembleDAgger, Menda et al., 2019).

The members run together, as one ``torch.vmap`` call over their stacked parameters
and buffers (:class:`VectorizedMembers`), in acting here and in training
(:class:`~torchrl_il.objectives.EnsembleBCLoss`). This is what tensordict's
``EnsembleModule`` does, but that module cannot hold these members: it builds its
copies from one module and re-initializes them itself, where an ensemble here holds
members initialized one after the other by their factory (the run's random draws)
and each fitted with its own input statistics. Nor are the members' tensors copied
once into a stacked ``TensorDictParams`` (``TensorDict.from_modules(*members,
as_module=True)``): those would be new leaves, so the members' own parameters, which
the optimizer trains, the state dict saves (``members.<i>.<name>``) and the
normalizer fitting writes, would no longer be what the ensemble computes with. The
stack is taken from the members' own tensors at every call instead (``torch.stack``
is differentiable, so each member's gradient reaches its own parameters), and the
module's state dict is the members' as before.

Acting, without gradients, runs at every environment step on a small batch, where the
vmap's own cost dominates (5 deterministic heads of 2x256 cost over four times one
head). Members made only of plain pieces (an input normalizer,
linear layers, elementwise activations, a bounded tanh: the deterministic head on its
own MLP) then skip it: their stacked forward is written out as the batched operations
the vmap runs, so bitwise its result, and the stacked tensors are kept between calls
until a member's tensor changes or an optimizer steps.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule, TensorDictModuleBase, set_interaction_type
from torch import nn
from torch.func import functional_call
from torch.optim.optimizer import register_optimizer_step_post_hook
from torchrl.data import TensorSpec
from torchrl.modules import MLP

from torchrl_il import keys
from torchrl_il.envs.registry import action_bounds
from torchrl_il.policies.chunking import ActionChunkPolicy
from torchrl_il.policies.deterministic import BoundedTanh
from torchrl_il.policies.networks import InputNormalizer

log = logging.getLogger(__name__)

__all__ = ["EnsemblePolicy", "VectorizedMembers"]

# Optimizer steps taken so far, by any optimizer: a fused optimizer (the trainer's
# ``Adam(fused=True)``) writes the parameters without bumping their ``_version``, so the
# kept stacks of :class:`VectorizedMembers` are keyed on this count too.
_optimizer_steps = 0


def _count_optimizer_step(optimizer: torch.optim.Optimizer, args: tuple, kwargs: dict) -> None:
    global _optimizer_steps
    _optimizer_steps += 1


register_optimizer_step_post_hook(_count_optimizer_step)


def _layout(module: nn.Module) -> tuple[list[list[str]], list[tuple[nn.Module, str]], tuple]:
    """The registered tensors of ``module``, each once: the names it has (a tensor registered
    in two submodules has two), the ``(submodule, attribute)`` to read it from, and a
    signature that two modules of one architecture share."""
    index: dict[int, int] = {}
    names: list[list[str]] = []
    slots: list[tuple[nn.Module, str]] = []
    shapes: list[tuple] = []
    for path, sub in module.named_modules():  # each submodule once, under its first path
        for kind, table in (("parameter", sub._parameters), ("buffer", sub._buffers)):
            for attr, tensor in table.items():
                if tensor is None:
                    continue
                name = f"{path}.{attr}" if path else attr
                j = index.get(id(tensor))
                if j is None:
                    j = index[id(tensor)] = len(names)
                    names.append([])
                    slots.append((sub, attr))
                    shapes.append((kind, tuple(tensor.shape), tensor.dtype, tensor.device, tensor.requires_grad))
                names[j].append(name)
    signature = (type(module), repr(module), tuple(zip(map(tuple, names), shapes)))
    return names, slots, signature


# Elementwise modules without tensors, applied to the stacked activations as they are
# (each checked bitwise against the vmap).
_ELEMENTWISE = (nn.ReLU, nn.Tanh, nn.ELU, nn.GELU, nn.SiLU, nn.LeakyReLU, nn.Identity)


def _rows(stacked: torch.Tensor) -> torch.Tensor:
    """``[num_modules, features] -> [num_modules, 1, features]``, broadcast over the rows."""
    return stacked.unsqueeze(1)


def _transposed(stacked: torch.Tensor) -> torch.Tensor:
    return stacked.transpose(1, 2)


def _normalize(h: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return (h - loc) / scale


def _linear(h: torch.Tensor, weight_t: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    # What ``F.linear`` is under vmap: a batched matmul, then the bias added
    # (``torch.baddbmm`` would round differently).
    h = torch.matmul(h, weight_t)
    return h if bias is None else h + bias


def _bounded_tanh(h: torch.Tensor, center: torch.Tensor, half_width: torch.Tensor) -> torch.Tensor:
    return center + half_width * torch.tanh(h)


# A fused step: a function of the ``[num_modules or 1, rows, features]`` activations and
# of views of stacked tensors, each named by its index in the layout and its view.
_Step = tuple[Callable[..., torch.Tensor], tuple[tuple[int, Callable[[torch.Tensor], torch.Tensor]], ...]]


def _fused_steps(module: nn.Module, slot: dict[int, int]) -> list[_Step] | None:
    """The stacked forward of ``module`` as steps, or ``None`` where it holds anything but
    the plain pieces (``slot``: a registered tensor's ``id`` to its index in the layout)."""
    if module._forward_hooks or module._forward_pre_hooks:
        return None
    kind = type(module)
    if kind is nn.Sequential or (kind is MLP and isinstance(module.out_features, int)):
        steps: list[_Step] = []
        for child in module:
            child_steps = _fused_steps(child, slot)
            if child_steps is None:
                return None
            steps += child_steps
        return steps
    if kind is InputNormalizer:
        return [(_normalize, ((slot[id(module.loc)], _rows), (slot[id(module.scale)], _rows)))]
    if kind is nn.Linear:
        bias = () if module.bias is None else ((slot[id(module.bias)], _rows),)
        return [(_linear, ((slot[id(module.weight)], _transposed), *bias))]
    if kind is BoundedTanh:
        return [(_bounded_tanh, ((slot[id(module.center)], _rows), (slot[id(module.half_width)], _rows)))]
    if kind in _ELEMENTWISE and not getattr(module, "inplace", False):
        return [(module, ())]
    return None


def _fused_plan(module: nn.Module, slots: list[tuple[nn.Module, str]]) -> tuple[str, str, list[_Step]] | None:
    """``(in_key, out_key, steps)`` of a plain ``TensorDictModule`` of one floating dtype, else ``None``."""
    # The module called plainly: its one input read, its one output written into the input.
    if not (type(module) is TensorDictModule and len(module.in_keys) == 1 and len(module.out_keys) == 1
            and module.out_keys_source == module.out_keys and module.out_keys[0] != "_" and module.inplace is True
            and module.method is None and not module.method_kwargs
            and getattr(module, "_kwargs", None) is None and not getattr(module, "_get_kwargs", None)
            and not module._forward_hooks and not module._forward_pre_hooks):
        return None
    tensors = [getattr(sub, attr) for sub, attr in slots]
    if len({t.dtype for t in tensors}) > 1 or not all(t.is_floating_point() for t in tensors):
        return None
    steps = _fused_steps(module.module, {id(t): j for j, t in enumerate(tensors)})
    return None if steps is None else (module.in_keys[0], module.out_keys[0], steps)


class VectorizedMembers:
    """Modules of one architecture called together: one ``torch.vmap`` over their stacked tensors.

    At every call, each registered parameter and buffer of the modules is stacked along
    a new leading dimension (``torch.stack``: gradients flow back to each module's own
    parameters, and in-place changes of them, an optimizer step or fitted input
    statistics, are seen at the next call), and the first module is called under
    ``torch.vmap`` with the stacked tensors swapped in (``torch.func.functional_call``),
    the way tensordict's ``EnsembleModule`` calls its copies. The modules must differ by
    the values of their registered tensors only (one factory built them, as
    :func:`~torchrl_il.objectives.build_learner` builds an ensemble's members); modules
    whose types, ``repr`` or tensors' names, shapes or dtypes differ are not vectorized.

    A module that draws random numbers (a latent head's latent, the common random
    numbers of a best-of-N rule) or branches on tensor values cannot run under
    ``torch.vmap``, and its draws could not be those of the modules run one by one: the
    first such call logs why (at debug level) and returns ``None``, as every call does from then on, and the
    caller runs the modules one after the other.

    Without gradients (acting, evaluation), modules made only of plain pieces skip the
    vmap (see :attr:`fused`): a ``TensorDictModule`` of one in-key and one out-key over
    ``nn.Sequential`` / ``MLP`` trees of ``InputNormalizer``, ``nn.Linear``, ``BoundedTanh``
    and elementwise activations (``ReLU``, ``Tanh``, ``ELU``, ``GELU``, ``SiLU``,
    ``LeakyReLU``, ``Identity``). Their stacked forward is computed directly with the
    operations the vmap runs on the stacked tensors (``F.linear`` is a batched
    ``torch.matmul`` plus the bias there), on tensors of the same layout, so the result is
    bitwise the vmap's. The stacked tensors are kept between such calls while every
    module's tensors are the same objects, at the same storage and ``_version``
    (``load_state_dict``, a normalizer fit, any ``copy_`` bumps it), and no optimizer
    has stepped (a fused one does not bump ``_version``); otherwise the call stacks
    afresh. A write through ``.data`` changes none of these, and is not seen until one
    of them changes. Under gradients (training) every call stacks and vmaps as above.

    Args:
        modules: at least one module, all of one architecture.

    Attributes:
        reason: why the modules are not vectorized; ``None`` while they are.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> mods = [TensorDictModule(torch.nn.Linear(3, 2), in_keys=["x"], out_keys=["y"]) for _ in range(4)]
        >>> together = VectorizedMembers(mods)
        >>> td = TensorDict({"x": torch.randn(5, 3)}, [5])
        >>> (y,) = together(td, lambda out: (out["y"],))
        >>> y.shape
        torch.Size([4, 5, 2])
        >>> torch.testing.assert_close(y[2], mods[2](td.copy())["y"])
    """

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        if not modules:
            raise ValueError("no modules to vectorize")
        self.modules = list(modules)
        layouts = [_layout(m) for m in self.modules]
        self._names = layouts[0][0]
        self._slots = [layout[1] for layout in layouts]
        self.reason: str | None = None
        if any(layout[2] != layouts[0][2] for layout in layouts[1:]):
            self.reason = "the modules differ in architecture"
        self._plan = _fused_plan(self.modules[0], self._slots[0])
        # Where each module's tensor of each slot is read at a fused call: a dictionary
        # look-up, as ``getattr`` on a module costs about a microsecond for each tensor.
        self._tables = [(sub._parameters if attr in sub._parameters else sub._buffers, attr)
                        for slots in zip(*self._slots) for sub, attr in slots]
        self._stack_sources: list[torch.Tensor] = []  # held, so that no ``id`` in the key is reused
        self._stack_key: tuple[int, list[tuple[int, int, int]]] | None = None
        self._arguments: list[tuple[torch.Tensor, ...]] = []

    @property
    def vectorized(self) -> bool:
        """Whether calls run the modules as one vmapped call."""
        return self.reason is None

    @property
    def fused(self) -> bool:
        """Whether calls without gradients compute the stacked forward directly, without the vmap."""
        return self.reason is None and self._plan is not None

    def stacked_state(self) -> dict[str, torch.Tensor]:
        """The modules' registered tensors stacked: ``name -> [num_modules, *shape]``.

        Names are those of the first module (every name of a tensor registered twice).
        """
        state = {}
        for names, slots in zip(self._names, zip(*self._slots)):
            stacked = torch.stack([getattr(sub, attr) for sub, attr in slots])
            for name in names:
                state[name] = stacked
        return state

    def _step_arguments(self) -> list[tuple[torch.Tensor, ...]]:
        """Each fused step's views of the stacked tensors, stacked again only where a module's tensor changed."""
        sources = [table[attr] for table, attr in self._tables]
        key = (_optimizer_steps, [(id(t), t._version, t.data_ptr()) for t in sources])
        if key != self._stack_key:
            n = len(self.modules)
            stacked = [torch.stack(sources[j:j + n]) for j in range(0, len(sources), n)]
            self._arguments = [tuple(view(stacked[j]) for j, view in args) for _, args in self._plan[2]]
            self._stack_key, self._stack_sources = key, sources
        return self._arguments

    def _fused_call(self, inputs: TensorDictBase, outputs: Callable) -> tuple[torch.Tensor, ...] | None:
        """The modules' outputs without the vmap, or ``None`` where the input is not the
        modules' one floating tensor on their device."""
        in_key, out_key, steps = self._plan
        x = inputs.get(in_key, None)
        if not isinstance(x, torch.Tensor) or x.dim() == 0:
            return None
        arguments = self._step_arguments()
        first = self._stack_sources[:1]
        if first and (x.dtype, x.device) != (first[0].dtype, first[0].device):
            return None
        h = x.reshape(1, -1, x.shape[-1])  # [1 (every module), rows, features]
        for (step, _), args in zip(steps, arguments):
            h = step(h, *args)
        n = len(self.modules)
        h = h.expand(n, *h.shape[1:]).reshape(n, *x.shape[:-1], h.shape[-1])
        # What each module's output holds, stacked: its input entries and its output.
        out = inputs.expand(n, *inputs.batch_size).set(out_key, h)
        return tuple(outputs(out))

    def _vmapped(self, inputs: TensorDictBase, outputs: Callable) -> tuple[torch.Tensor, ...]:
        template = self.modules[0]

        def call(state: dict[str, torch.Tensor], td: TensorDictBase) -> tuple[torch.Tensor, ...]:
            # tie_weights=False: every name is given, and a submodule reached by two paths
            # (a policy's ``head`` and ``module.1``) must be swapped once, not twice.
            out = functional_call(template, state, (td.copy(),), tie_weights=False)
            return tuple(outputs(out))

        return torch.vmap(call, in_dims=(0, None), randomness="error")(self.stacked_state(), inputs)

    def __call__(
        self, inputs: TensorDictBase, outputs: Callable[[TensorDictBase], Sequence[torch.Tensor]]
    ) -> tuple[torch.Tensor, ...] | None:
        """``outputs(module(inputs.copy()))`` of every module, each stacked on a new leading dimension.

        Args:
            inputs: what every module reads (not written to: each reads a shallow copy).
            outputs: picks the tensors to return from a module's output.

        Returns:
            The picked tensors, ``[num_modules, ...]`` each, or ``None`` where the modules
            are not vectorized (see :attr:`reason`).
        """
        if self.reason is not None:
            return None
        if self._plan is not None and not torch.is_grad_enabled() and not torch.compiler.is_compiling():
            fused = self._fused_call(inputs, outputs)
            if fused is not None:
                return fused
        if torch.compiler.is_compiling():
            return self._vmapped(inputs, outputs)
        try:
            return self._vmapped(inputs, outputs)
        except RuntimeError as err:
            self.reason = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
            # Nothing for the user to act on: the modules run one by one, as they always did.
            log.debug("the %d %s modules cannot run as one torch.vmap call (%s); they run one after the other",
                      len(self.modules), type(self.modules[0]).__name__, self.reason)
            return None


def _sum_of(stacked: torch.Tensor) -> torch.Tensor:
    """``stacked.sum(0)`` added up in order, elementwise: the same for a row whatever the other rows."""
    total = stacked[0]
    for part in stacked[1:]:
        total = total + part
    return total


class EnsemblePolicy(TensorDictModuleBase):
    """Runs every member on the observation; ``"action"`` is the mean of their modes.

    ``"action_spread"`` (``[..., 1]``) is the largest, over action dimensions, of the
    members' standard deviation divided by the action range.

    The members' modes are computed in one vmapped call (:class:`VectorizedMembers`,
    see the module's docstring for why not tensordict's ``EnsembleModule``), equal to
    calling them one after the other; without gradients, deterministic heads on their
    own MLP skip the vmap for the same operations written out, bitwise its result.
    Members of different architectures, or heads that draw random numbers when they
    act, are called one after the other. The state dict is the members'
    (``members.<i>.<name>``).

    Args:
        members: policies writing ``"action"``, all over the same observation.

    Keyword Args:
        action_spec: the task's bounded action spec.
        vectorize: run the members as one vmapped call where they allow it; ``False``
            always calls them one after the other.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies import make_deterministic_policy
        >>> members = [make_deterministic_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,)))
        ...            for _ in range(3)]
        >>> ens = EnsemblePolicy(members, action_spec=Bounded(-1, 1, shape=(1,)))
        >>> from tensordict import TensorDict
        >>> ens(TensorDict({"observation": torch.zeros(2, 3)}, [2]))["action_spread"].shape
        torch.Size([2, 1])
        >>> ens.vectorized
        True
    """

    def __init__(self, members: Sequence[TensorDictModuleBase], *, action_spec: TensorSpec,
                 vectorize: bool = True) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        if any(isinstance(m, ActionChunkPolicy) for member in members for m in member.modules()):
            # The members act on copies of the step, so a chunk held across steps would not be carried.
            raise ValueError("an ensemble's members cannot execute action chunks (policy.chunk > 1); use chunk=1")
        self.members = nn.ModuleList(members)
        self.in_keys = list(dict.fromkeys(k for m in members for k in m.in_keys))
        self.out_keys = [keys.ACTION, keys.ACTION_SPREAD]
        low, high = action_bounds(action_spec)
        self.register_buffer("range", high - low, persistent=False)
        self.vectorize = vectorize
        self._together = VectorizedMembers(list(members))
        if not vectorize:
            self._together.reason = "vectorize=False"

    @property
    def vectorized(self) -> bool:
        """Whether the members act as one vmapped call (see :class:`VectorizedMembers`)."""
        return self._together.vectorized

    def member_actions(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Every member's mode, ``[num_members, *batch, action_dim]``; ``tensordict`` is not written."""
        inputs = tensordict.select(*self.in_keys, strict=False)
        with set_interaction_type(InteractionType.DETERMINISTIC):
            together = self._together(inputs, lambda out: (out.get(keys.ACTION),))
            if together is not None:
                return together[0]
            return torch.stack([m(inputs.copy()).get(keys.ACTION) for m in self.members])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = self.member_actions(tensordict)
        # The mean and the (population) standard deviation over the members, summed one
        # member at a time: a reduction over the leading dimension picks its kernel, and
        # so its rounding, by the number of rows, and a row's action must not depend on
        # how many environments act beside it.
        n = actions.shape[0]
        mean = _sum_of(actions) / n
        std = torch.sqrt(_sum_of((actions - mean) ** 2) / n)
        tensordict.set(keys.ACTION, mean)
        tensordict.set(keys.ACTION_SPREAD, (std / self.range).amax(-1, keepdim=True))
        return tensordict
