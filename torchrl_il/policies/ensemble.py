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
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, set_interaction_type
from torch import nn
from torch.func import functional_call
from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.envs.registry import action_bounds

log = logging.getLogger(__name__)

__all__ = ["EnsemblePolicy", "VectorizedMembers"]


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

    @property
    def vectorized(self) -> bool:
        """Whether calls run the modules as one vmapped call."""
        return self.reason is None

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


class EnsemblePolicy(TensorDictModuleBase):
    """Runs every member on the observation; ``"action"`` is the mean of their modes.

    ``"action_spread"`` (``[..., 1]``) is the largest, over action dimensions, of the
    members' standard deviation divided by the action range.

    The members' modes are computed in one vmapped call (:class:`VectorizedMembers`,
    see the module's docstring for why not tensordict's ``EnsembleModule``), equal to
    calling them one after the other; members of different architectures, or heads
    that draw random numbers when they act, are called one after the other. The state
    dict is the members' (``members.<i>.<name>``).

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
        tensordict.set(keys.ACTION, actions.mean(0))
        spread = (actions.std(0, unbiased=False) / self.range).amax(-1, keepdim=True)
        tensordict.set(keys.ACTION_SPREAD, spread)
        return tensordict
