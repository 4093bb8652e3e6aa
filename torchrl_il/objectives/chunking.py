"""The loss of a policy of action chunks: its head's own loss on chunks of k labels.

A chunked head (:class:`~torchrl_il.policies.ActionChunkPolicy`) is trained to predict,
at each visited state, the expert's labels of that step and of the ``k - 1`` steps
that follow it in the same episode. The targets are built once, when transitions
enter the replay buffer (:func:`chunk_targets`, through the loss's data hook
``prepare``), as two more stored columns: ``"expert_action_chunk"`` ``[N, k, d]`` and
``"chunk_is_pad"`` ``[N, k]``, True where the episode ends before the step (the label
there repeats the episode's last one, as TorchRL's ``ActionChunkTransform`` pads). A
minibatch then gathers them like any other column, so the compiled whole-step fast
path still applies, and the head's loss adds nothing for the padded steps and averages
over the others. Transitions that come with their own chunk labels (DAgger's, the
expert's own rollout from each state the learner visited) keep them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import ActionChunkTransform
from torchrl.objectives import LossModule

from torchrl_il import keys
from torchrl_il.objectives.heads import HeadLoss
from torchrl_il.policies.backbones.inputs import episode_positions
from torchrl_il.policies.chunking import ActionChunkPolicy

__all__ = ["ActionChunkLoss", "chunk_targets"]


def chunk_targets(
    data: TensorDictBase,
    chunk: int,
    *,
    label_key: NestedKey = keys.EXPERT_ACTION,
    chunk_key: NestedKey = keys.EXPERT_ACTION_CHUNK,
    pad_key: NestedKey = keys.CHUNK_IS_PAD,
) -> TensorDictBase:
    """A shallow copy of flat transitions with each one's next ``chunk`` labels of its episode.

    Transitions must be ordered by episode and time (what the collectors and the
    aggregated datasets store). Step ``j`` of transition ``t``'s chunk is the label of
    transition ``t + j`` where that is in the same stretch of consecutive steps (the same
    episode, and no gap in its ``"step_count"``: an expert takeover labelled from
    mid-episode is a stretch of its own, see
    :func:`~torchrl_il.policies.backbones.episode_positions`); past the stretch's end the
    label is its last one and ``pad_key`` is True. The windows are TorchRL's
    ``ActionChunkTransform``, run over the whole flat dataset as one trajectory whose
    ``("next", "done")`` marks each stretch's last step.

    Args:
        data: flat transitions ``[N]``.
        chunk: ``k``.

    Keyword Args:
        label_key: the per-step label.
        chunk_key: where the ``[N, k, d]`` labels are written.
        pad_key: where the ``[N, k]`` padding mask is written.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> data = TensorDict({"expert_action": torch.arange(5.0).unsqueeze(-1),
        ...                    "episode": torch.tensor([0, 0, 0, 1, 1])}, [5])
        >>> out = chunk_targets(data, 3)
        >>> out["expert_action_chunk"][..., 0].tolist()
        [[0.0, 1.0, 2.0], [1.0, 2.0, 2.0], [2.0, 2.0, 2.0], [3.0, 4.0, 4.0], [4.0, 4.0, 4.0]]
        >>> out["chunk_is_pad"].long().tolist()
        [[0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 0, 1], [0, 1, 1]]
    """
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1, got {chunk}")
    data = data.copy()
    label = data.get(label_key)
    n = label.shape[0]
    position = episode_positions(data)
    last = torch.ones(n, dtype=torch.bool)
    last[:-1] = position[1:] == 0
    window = TensorDict({label_key: label.unsqueeze(0), (keys.NEXT, keys.DONE): last.reshape(1, n, 1)}, [1, n])
    window = ActionChunkTransform(chunk, action_key=label_key, chunk_key=chunk_key, pad_key=pad_key,
                                  done_key=keys.DONE)(window)
    data.set(chunk_key, window.get(chunk_key).squeeze(0))
    data.set(pad_key, window.get(pad_key).squeeze(0))
    return data


class ActionChunkLoss(LossModule):
    """Trains an :class:`~torchrl_il.policies.ActionChunkPolicy` with its head's loss on chunked labels.

    The head's loss (the one :func:`~torchrl_il.objectives.make_loss` gives the head
    alone) is set to read the chunk of labels and its padding mask; each step of a
    chunk is one term of it (a log-likelihood, a squared error, a noise-prediction
    error), the padded steps add nothing and the mean is over the others. The
    multimodal heads work on flat actions, so their labels are flattened to ``[*B, k *
    d]`` first.

    Args:
        actor_network: the policy.
        head_loss: the loss of ``actor_network.head``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.objectives import make_loss
        >>> from torchrl_il.policies import make_policy
        >>> policy = make_policy("gaussian", Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), chunk=4,
        ...                      num_cells=(16,))
        >>> loss = make_loss(policy)
        >>> data = TensorDict({"observation": torch.randn(10, 3), "expert_action": torch.zeros(10, 2),
        ...                    "episode": torch.zeros(10, dtype=torch.long)}, [10])
        >>> batch = loss.prepare(data).select(*loss.in_keys)
        >>> type(loss).__name__, batch["expert_action_chunk"].shape, loss(batch)["loss_bc"].shape
        ('ActionChunkLoss', torch.Size([10, 4, 2]), torch.Size([]))
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read by the loss.

        Attributes:
            expert_action: the per-step label the chunks are built from (by
                :meth:`ActionChunkLoss.prepare`). Defaults to ``"expert_action"``.
            expert_action_chunk: the chunk of labels. Defaults to ``"expert_action_chunk"``.
            chunk_is_pad: True on the steps of a chunk past its episode's end.
                Defaults to ``"chunk_is_pad"``.
            observation: what the head reads, for a head loss that reads an
                observation entry of its own (a backbone sets its features). Defaults
                to ``"observation"``.
        """

        expert_action: NestedKey = keys.EXPERT_ACTION
        expert_action_chunk: NestedKey = keys.EXPERT_ACTION_CHUNK
        chunk_is_pad: NestedKey = keys.CHUNK_IS_PAD
        observation: NestedKey = keys.OBSERVATION

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_bc", "action_error"]

    def __init__(self, actor_network: ActionChunkPolicy, head_loss: LossModule) -> None:
        super().__init__()
        if not isinstance(actor_network, ActionChunkPolicy):
            raise TypeError(f"ActionChunkLoss trains an ActionChunkPolicy, got {type(actor_network).__name__}")
        self.actor_network = actor_network
        self.head_loss = head_loss
        self.chunk = actor_network.chunk
        self._flat = isinstance(head_loss, HeadLoss)
        self._forward_value_estimator_keys()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """Points the head's loss at the chunk entries (and at this loss's observation entry)."""
        accepted = {f.name for f in fields(self.head_loss.tensor_keys)}
        wanted = {"expert_action": self.tensor_keys.expert_action_chunk,
                  "chunk_is_pad": self.tensor_keys.chunk_is_pad,
                  "action": self.actor_network.chunk_key,
                  "observation": self.tensor_keys.observation}
        self.head_loss.set_keys(**{name: key for name, key in wanted.items() if name in accepted})

    @property
    def target_keys(self) -> list[NestedKey]:
        """The stored entries that stand for the label: the chunk and its padding mask."""
        return [self.tensor_keys.expert_action_chunk, self.tensor_keys.chunk_is_pad]

    @property
    def in_keys(self):
        return list(dict.fromkeys([*self.head_loss.in_keys, *self.target_keys]))

    def prepare(self, data: TensorDictBase) -> TensorDictBase:
        """Adds the chunk targets to flat transitions ordered by episode and time (:func:`chunk_targets`).

        Transitions that already carry their chunk labels and padding mask (DAgger's,
        the expert's own rollout from each visited state, see
        :class:`~torchrl_il.collectors.ChunkLabeller`) keep them.

        Raises:
            ValueError: the stored chunks are not of this loss's length.
        """
        chunk_key, pad_key = self.tensor_keys.expert_action_chunk, self.tensor_keys.chunk_is_pad
        if chunk_key in data.keys(True) and pad_key in data.keys(True):
            stored = data.get(chunk_key).shape[1]
            if stored != self.chunk:
                raise ValueError(f"the transitions carry chunk labels of {stored} steps; the policy predicts "
                                 f"chunks of {self.chunk}")
            return data
        return chunk_targets(data, self.chunk, label_key=self.tensor_keys.expert_action,
                             chunk_key=self.tensor_keys.expert_action_chunk, pad_key=self.tensor_keys.chunk_is_pad)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._flat:
            tensordict = tensordict.copy()
            key = self.tensor_keys.expert_action_chunk
            tensordict.set(key, tensordict.get(key).flatten(-2))
        return self.head_loss(tensordict)
