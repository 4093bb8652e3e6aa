"""Where a labelled transition came from, stored as an integer ``"source"`` entry.

:func:`set_source` is the one writer of that entry, and :func:`tag_round` the one
writer of a round's ``"round"`` and episode ids, so every dataset agrees on them.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_il import keys

#: The expert drove (plain demonstrations, DART's noisy expert, beta = 1 rounds).
DEMONSTRATION = 0
#: A mixture of expert and learner drove and the expert labelled (DAgger rounds).
ROLLOUT = 1
#: A perturbed state near a demonstration, labelled by the expert (corrective BC).
CORRECTIVE = 2
#: The expert took over from the learner (expert-gated DAgger).
TAKEOVER = 3

#: code -> name, for logs and metadata.
SOURCE_NAMES = {DEMONSTRATION: "demonstration", ROLLOUT: "rollout", CORRECTIVE: "corrective",
                TAKEOVER: "takeover"}

__all__ = ["CORRECTIVE", "DEMONSTRATION", "ROLLOUT", "SOURCE_NAMES", "TAKEOVER", "set_source", "tag_round"]


def set_source(data: TensorDictBase, source: int) -> TensorDictBase:
    """Marks every transition of a flat TensorDict as coming from ``source``, in place.

    Example:
        >>> from tensordict import TensorDict
        >>> set_source(TensorDict(batch_size=[2]), TAKEOVER)["source"].tolist()
        [3, 3]
    """
    return data.set(keys.SOURCE, torch.full((data.shape[0],), source, dtype=torch.long))


def tag_round(data: TensorDictBase, round_index: int, episode_offset: int) -> TensorDictBase:
    """Tags a round's transitions with ``"round"`` and episode ids unique across rounds, in place.

    The round's episode ids are renumbered densely, in their order, from
    ``episode_offset`` (the episodes of earlier rounds); transitions without a
    ``"source"`` are marked :data:`DEMONSTRATION`.

    Example:
        >>> from tensordict import TensorDict
        >>> td = tag_round(TensorDict({"episode": torch.tensor([4, 4, 9])}, batch_size=[3]), 2, 10)
        >>> td["episode"].tolist(), td["round"].tolist(), td["source"].tolist()
        ([10, 10, 11], [2, 2, 2], [0, 0, 0])
    """
    data.set(keys.ROUND, torch.full((data.shape[0],), round_index, dtype=torch.long))
    if keys.SOURCE not in data.keys():
        set_source(data, DEMONSTRATION)
    _, dense = torch.unique(data.get(keys.EPISODE), return_inverse=True)
    return data.set(keys.EPISODE, dense + episode_offset)
