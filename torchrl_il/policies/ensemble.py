"""An ensemble of policy heads: acts with their mean, reports their spread.

The spread of independently initialized heads trained on the same data is small
where the data is and grows away from it, which is what the uncertainty gate of
expert-gated DAgger reads (EnsembleDAgger, Menda et al., 2019).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, set_interaction_type
from torch import nn
from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.envs.registry import action_bounds

__all__ = ["EnsemblePolicy"]


class EnsemblePolicy(TensorDictModuleBase):
    """Runs every member on the observation; ``"action"`` is the mean of their modes.

    ``"action_spread"`` (``[..., 1]``) is the largest, over action dimensions, of the
    members' standard deviation divided by the action range.

    Args:
        members: policies writing ``"action"``, all over the same observation.

    Keyword Args:
        action_spec: the task's bounded action spec.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies import make_deterministic_policy
        >>> members = [make_deterministic_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,)))
        ...            for _ in range(3)]
        >>> ens = EnsemblePolicy(members, action_spec=Bounded(-1, 1, shape=(1,)))
        >>> from tensordict import TensorDict
        >>> ens(TensorDict({"observation": torch.zeros(2, 3)}, [2]))["action_spread"].shape
        torch.Size([2, 1])
    """

    def __init__(self, members: Sequence[TensorDictModuleBase], *, action_spec: TensorSpec) -> None:
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        self.members = nn.ModuleList(members)
        self.in_keys = list(dict.fromkeys(k for m in members for k in m.in_keys))
        self.out_keys = [keys.ACTION, keys.ACTION_SPREAD]
        low, high = action_bounds(action_spec)
        self.register_buffer("range", high - low, persistent=False)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = tensordict.select(*self.in_keys, strict=False)
        with set_interaction_type(InteractionType.DETERMINISTIC):
            actions = torch.stack([m(inputs.copy()).get(keys.ACTION) for m in self.members])
        tensordict.set(keys.ACTION, actions.mean(0))
        spread = (actions.std(0, unbiased=False) / self.range).amax(-1, keepdim=True)
        tensordict.set(keys.ACTION_SPREAD, spread)
        return tensordict
