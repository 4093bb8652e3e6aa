"""Action chunks: a head predicts the next k actions, a wrapper executes them.

With ``policy.chunk = k > 1`` the head (``gaussian``, ``deterministic``, ``diffusion``
or ``act``) is built to predict ``k`` actions at once, writing
``"action_chunk"`` (``k * action_dim`` outputs, reshaped to ``[*B, k, action_dim]``),
and :class:`ActionChunkPolicy` turns the chunks into one action per step, in one of
two ways:

* receding horizon (``execute = e``, default ``k``): the policy plans a chunk, executes
  its first ``e`` actions, then plans again (Chi et al., 2023, "Diffusion Policy");
* temporal ensembling (``temporal_ensemble = m``): a chunk is planned at every step,
  and the executed action is the weighted mean of every stored prediction for this
  step, weights ``exp(-m * i)`` with ``i = 0`` the oldest (Zhao et al., 2023, "Learning
  fine-grained bimanual manipulation with low-cost hardware", ACT).

What the policy remembers (the stored chunk and how far it has been executed, or the
past predictions) lives in the TensorDict under ``("policy_state", ...)``, added to an
environment by :meth:`ActionChunkPolicy.make_primer`, reset where ``"is_init"`` is set
and carried from step to step by TorchRL, one per environment of a batch, like a
recurrent policy's hidden state. When someone else's action was executed (the expert
of DAgger's mixture or of a takeover), :meth:`ActionChunkPolicy.replan_where` marks the
stored chunk stale, so the learner plans afresh at its next step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_il import keys
from torchrl_il.policies.multimodal.base import POLICY_STATE

__all__ = [
    "CHUNK",
    "CHUNK_COUNT",
    "CHUNK_HEADS",
    "CHUNK_HISTORY",
    "CHUNK_OPTIONS",
    "CHUNK_STEP",
    "ActionChunkPolicy",
    "check_chunking",
    "make_chunked_policy",
]

#: The heads that can predict action chunks (``policy.chunk > 1``).
CHUNK_HEADS = ("gaussian", "deterministic", "diffusion", "act")
#: The policy options that configure chunking (the wrapper's, not the head's factory's).
CHUNK_OPTIONS = ("chunk", "execute", "temporal_ensemble")

#: Receding horizon: the stored chunk ``[*B, k, action_dim]`` and the index of the next
#: action to execute in it ``[*B, 1]`` (at ``execute`` or beyond, the policy plans again).
CHUNK = (POLICY_STATE, "chunk")
CHUNK_STEP = (POLICY_STATE, "chunk_step")
#: Temporal ensembling: the last ``k`` predicted chunks ``[*B, k, k, action_dim]``, the
#: newest first, and how many of them belong to the current stretch ``[*B, 1]``.
CHUNK_HISTORY = (POLICY_STATE, "chunk_history")
CHUNK_COUNT = (POLICY_STATE, "chunk_count")


def check_chunking(
    name: str | None,
    chunk: int = 1,
    execute: int | None = None,
    temporal_ensemble: float | None = None,
    *,
    prefix: str = "",
) -> None:
    """Refuses chunking options that do not go together, in one line.

    The rules: ``chunk >= 1``; ``execute`` unset (it is then ``chunk``) or in ``[1,
    chunk]``; ``temporal_ensemble`` unset or at least 0, only with ``chunk > 1`` and
    never beside ``execute`` (ensembling plans at every step); ``chunk > 1`` only for
    the heads of :data:`CHUNK_HEADS`.

    Args:
        name: the head's name (``None``: not checked against :data:`CHUNK_HEADS`).
        chunk: the actions predicted at once.
        execute: the actions executed before planning again.
        temporal_ensemble: the ensembling rate ``m``.

    Keyword Args:
        prefix: put before the option names in the message (``"policy."`` for the config).

    Raises:
        ValueError: the first rule broken.

    Example:
        >>> check_chunking("mog", 4)
        Traceback (most recent call last):
        ...
        ValueError: chunk=4 is not available with policy=mog; the heads that take action chunks: gaussian, deterministic, diffusion, act
    """
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"{prefix}chunk must be an integer of at least 1, got {chunk}")
    if execute is not None and (isinstance(execute, bool) or not isinstance(execute, int)
                                or not 1 <= execute <= chunk):
        raise ValueError(f"{prefix}execute must be in [1, {prefix}chunk={chunk}], got {execute}")
    if temporal_ensemble is not None:
        if execute is not None:
            raise ValueError(f"{prefix}temporal_ensemble plans at every step; it cannot be set beside "
                             f"{prefix}execute={execute} (unset one of them)")
        if not temporal_ensemble >= 0:
            raise ValueError(f"{prefix}temporal_ensemble must be at least 0, got {temporal_ensemble}")
        if chunk == 1:
            raise ValueError(f"{prefix}temporal_ensemble needs {prefix}chunk above 1 (a chunk of one action "
                             "has nothing to ensemble)")
    if chunk > 1 and name is not None and name not in CHUNK_HEADS:
        raise ValueError(f"{prefix}chunk={chunk} is not available with policy={name}; the heads that take "
                         f"action chunks: {', '.join(CHUNK_HEADS)}")


class ActionChunkPolicy(TensorDictModuleBase):
    """Executes the action chunks a head predicts: by receding horizon or by temporal ensembling.

    The head reads the observation (or a backbone's features) and writes ``chunk_key``,
    ``[*B, k, action_dim]`` or the same flattened (``[*B, k * action_dim]``, the
    diffusion and ACT heads' layout). This module writes ``action_key``, one action per step:

    * receding horizon (``temporal_ensemble=None``): where an episode starts, where the
      stored chunk has been executed ``execute`` times, or where it was marked stale
      (:meth:`replan_where`), the head plans a new chunk; otherwise the next stored
      action is executed and the head is not called (its own state, a diffusion head's
      held noise, is carried as it was). The head runs on the whole batch when any
      environment plans, and only those environments take its chunk;
    * temporal ensembling (``temporal_ensemble=m``): the head plans at every step; the
      prediction of the chunk planned ``a`` steps ago for this step is its action
      ``a``, and the executed action is the mean of the ``n <= k`` predictions of the
      current stretch (since the episode started or the chunk was marked stale)
      weighted by ``exp(-m * i)``, ``i = 0`` the oldest (ACT's rule: ``m = 0`` is the
      plain mean, a larger ``m`` trusts the oldest plan more).

    Args:
        head: the chunk-predicting head (built with ``chunk=k`` and
            ``action_key=chunk_key``).
        action_spec: the task's action spec (one step).

    Keyword Args:
        chunk: ``k``, the actions the head predicts at once (at least 2).
        execute: receding horizon: the actions executed before planning again, in
            ``[1, chunk]``; ``None`` means ``chunk``.
        temporal_ensemble: the rate ``m >= 0`` of temporal ensembling; ``None``:
            receding horizon.
        action_key: the entry written.
        chunk_key: the entry the head writes.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies import make_deterministic_policy
        >>> spec = Bounded(-1, 1, shape=(2,))
        >>> head = make_deterministic_policy(Unbounded(shape=(3,)), spec, num_cells=(8,), chunk=4,
        ...                                  action_key="action_chunk")
        >>> policy = ActionChunkPolicy(head, spec, chunk=4, execute=2)
        >>> td = policy(TensorDict({"observation": torch.zeros(5, 3),
        ...                         "is_init": torch.ones(5, 1, dtype=torch.bool)}, [5]))
        >>> td["action"].shape, td["next", "policy_state", "chunk"].shape, td["next", "policy_state", "chunk_step"][0]
        (torch.Size([5, 2]), torch.Size([5, 4, 2]), tensor([1]))
    """

    def __init__(
        self,
        head: TensorDictModuleBase,
        action_spec: TensorSpec,
        *,
        chunk: int,
        execute: int | None = None,
        temporal_ensemble: float | None = None,
        action_key: str = keys.ACTION,
        chunk_key: str = keys.ACTION_CHUNK,
    ) -> None:
        super().__init__()
        check_chunking(None, chunk, execute, temporal_ensemble)
        if chunk < 2:
            raise ValueError(f"an ActionChunkPolicy needs chunk of at least 2, got {chunk}; chunk=1 is the head alone")
        self.head = head
        self.chunk = chunk
        self.temporal_ensemble = None if temporal_ensemble is None else float(temporal_ensemble)
        self.execute = 1 if temporal_ensemble is not None else (chunk if execute is None else execute)
        self.act_dim = int(action_spec.shape[-1])
        self.action_key = action_key
        self.chunk_key = chunk_key
        # The head's own state entries (a diffusion head's held noise): carried where it does not run.
        self._head_state = [key for key in head.out_keys if isinstance(key, tuple) and key[0] == keys.NEXT]
        own = [CHUNK, CHUNK_STEP] if self.temporal_ensemble is None else [CHUNK_HISTORY, CHUNK_COUNT]
        self._own_state = own
        head_in = [key for key in head.in_keys if key != chunk_key]
        self.in_keys = list(dict.fromkeys([*head_in, keys.IS_INIT, *own]))
        self.out_keys = list(dict.fromkeys([action_key, *[(keys.NEXT, *key) for key in own], *self._head_state]))

    # -- state ---------------------------------------------------------------------
    def make_primer(self) -> list[TensorDictPrimer]:
        """The transforms that add the chunk state (and the head's own) to an environment."""
        k, d = self.chunk, self.act_dim
        if self.temporal_ensemble is None:
            entries = {CHUNK[1]: Unbounded(shape=(k, d)), CHUNK_STEP[1]: Unbounded(shape=(1,), dtype=torch.int64)}
        else:
            entries = {CHUNK_HISTORY[1]: Unbounded(shape=(k, k, d)),
                       CHUNK_COUNT[1]: Unbounded(shape=(1,), dtype=torch.int64)}
        primers = [TensorDictPrimer(Composite({POLICY_STATE: Composite(entries)}), expand_specs=True)]
        head_primer = getattr(self.head, "make_primer", lambda: None)()
        if head_primer is not None:
            primers.extend(head_primer if isinstance(head_primer, (list, tuple)) else [head_primer])
        return primers

    def replan_where(self, tensordict: TensorDictBase, stale: torch.Tensor) -> None:
        """Marks the chunk stale where ``stale [*B, 1]`` is True: the next step plans afresh.

        Called after this step's forward, on the same TensorDict, by whoever executed
        another action than this policy's (the expert/learner mixture): the next
        state's chunk counts as executed (receding horizon) or its past predictions
        are dropped (temporal ensembling).
        """
        if self.temporal_ensemble is None:
            key = (keys.NEXT, *CHUNK_STEP)
            position = tensordict.get(key)
            tensordict.set(key, torch.where(stale, torch.full_like(position, self.execute), position))
        else:
            key = (keys.NEXT, *CHUNK_COUNT)
            count = tensordict.get(key)
            tensordict.set(key, torch.where(stale, torch.zeros_like(count), count))

    # -- acting --------------------------------------------------------------------
    def _plan(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The head's chunk, ``[*B, k, action_dim]``."""
        planned = self.head(tensordict).get(self.chunk_key)
        if planned.shape[-1] != self.act_dim:
            planned = planned.unflatten(-1, (self.chunk, self.act_dim))
        return planned

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(keys.IS_INIT, None)
        if self.temporal_ensemble is None:
            action = self._receding(tensordict, is_init)
        else:
            action = self._ensembled(tensordict, is_init)
        tensordict.set(self.action_key, action)
        return tensordict

    def _receding(self, tensordict: TensorDictBase, is_init: torch.Tensor | None) -> torch.Tensor:
        stored = tensordict.get(CHUNK, None)
        position = tensordict.get(CHUNK_STEP, None)
        head_state = [tensordict.get(key[1:], None) for key in self._head_state]
        if stored is None or position is None or any(state is None for state in head_state):
            stored = self._plan(tensordict)
            position = torch.zeros(*stored.shape[:-2], 1, dtype=torch.int64, device=stored.device)
        else:
            replan = position >= self.execute
            if is_init is not None:
                replan = replan | is_init.reshape(replan.shape)
            if bool(replan.any()):
                planned = self._plan(tensordict)
                stored = torch.where(replan.unsqueeze(-1), planned, stored)
                position = torch.where(replan, torch.zeros_like(position), position)
            else:
                for key, state in zip(self._head_state, head_state):
                    tensordict.set(key, state)
        index = position.unsqueeze(-1).expand(*position.shape[:-1], 1, self.act_dim)
        tensordict.set((keys.NEXT, *CHUNK), stored)
        tensordict.set((keys.NEXT, *CHUNK_STEP), position + 1)
        return stored.gather(-2, index).squeeze(-2)

    def _ensembled(self, tensordict: TensorDictBase, is_init: torch.Tensor | None) -> torch.Tensor:
        k = self.chunk
        history = tensordict.get(CHUNK_HISTORY, None)
        count = tensordict.get(CHUNK_COUNT, None)
        planned = self._plan(tensordict)
        if history is None or count is None:
            history = planned.new_zeros(*planned.shape[:-2], k, k, self.act_dim)
            count = torch.zeros(*planned.shape[:-2], 1, dtype=torch.int64, device=planned.device)
        elif is_init is not None:
            count = torch.where(is_init.reshape(count.shape), torch.zeros_like(count), count)
        # Newest first: history[..., a, :, :] is the chunk planned a steps ago.
        history = torch.cat([planned.unsqueeze(-3), history[..., :-1, :, :]], -3)
        count = (count + 1).clamp(max=k)
        # The chunk planned a steps ago predicts this step with its action a.
        predictions = torch.diagonal(history, dim1=-3, dim2=-2).transpose(-1, -2)  # [*B, k, d]
        age = torch.arange(k, device=planned.device)
        oldest_first = (count - 1 - age).clamp(min=0)  # i of ACT's weights
        weights = torch.where(age < count, torch.exp(-self.temporal_ensemble * oldest_first.to(planned.dtype)),
                              torch.zeros((), dtype=planned.dtype))
        tensordict.set((keys.NEXT, *CHUNK_HISTORY), history)
        tensordict.set((keys.NEXT, *CHUNK_COUNT), count)
        return (weights.unsqueeze(-1) * predictions).sum(-2) / weights.sum(-1, keepdim=True)

    def extra_repr(self) -> str:
        rule = (f"execute={self.execute}" if self.temporal_ensemble is None
                else f"temporal_ensemble={self.temporal_ensemble}")
        return f"chunk={self.chunk}, {rule}"


def make_chunked_policy(
    factory: Callable[..., TensorDictModuleBase],
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    chunk: int = 1,
    execute: int | None = None,
    temporal_ensemble: float | None = None,
    name: str | None = None,
    **options: Any,
) -> TensorDictModuleBase:
    """``factory(observation_spec, action_spec, **options)``, predicting and executing action chunks.

    With ``chunk=1`` (and neither ``execute`` above 1 nor ``temporal_ensemble``) this is
    the head itself, exactly as the factory builds it; otherwise the head is built
    with ``chunk`` and ``action_key="action_chunk"`` and wrapped in an
    :class:`ActionChunkPolicy`.

    Args:
        factory: a head factory of the ``policy`` group.
        observation_spec: what the head reads.
        action_spec: the task's action spec.

    Keyword Args:
        chunk: the actions predicted at once.
        execute: receding horizon: actions executed before planning again (``None``: ``chunk``).
        temporal_ensemble: ACT's temporal ensembling rate ``m`` (``None``: receding horizon).
        name: the head's name, checked against :data:`CHUNK_HEADS`.
        **options: the head's own options.

    Raises:
        ValueError: options that do not go together (:func:`check_chunking`).

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies import make_gaussian_policy
        >>> policy = make_chunked_policy(make_gaussian_policy, Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)),
        ...                              chunk=8, temporal_ensemble=0.1, num_cells=(16,))
        >>> type(policy).__name__, policy.chunk, policy.temporal_ensemble
        ('ActionChunkPolicy', 8, 0.1)
        >>> type(make_chunked_policy(make_gaussian_policy, Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)))).__name__
        'ProbabilisticActor'
    """
    check_chunking(name, chunk, execute, temporal_ensemble)
    if chunk == 1:
        return factory(observation_spec, action_spec, **options)
    head = factory(observation_spec, action_spec, chunk=chunk, action_key=keys.ACTION_CHUNK, **options)
    return ActionChunkPolicy(head, action_spec, chunk=chunk, execute=execute, temporal_ensemble=temporal_ensemble)
