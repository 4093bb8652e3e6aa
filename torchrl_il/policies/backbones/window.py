"""``backbone=history`` (and ``mlp`` with extra inputs): a window of the last k inputs.

The window is the concatenation of the learner's inputs at steps ``t - k + 1 .. t``,
oldest first. Before an episode's first step there is nothing to see, so those
slots are zeros (TorchRL's ``CatFrames`` would repeat the first frame unless told
``padding="constant"``); nothing of the previous episode is carried over. When
acting, the window is a state entry ``("policy_state", "history")`` reset wherever
``"is_init"`` is set; for training it is built from the dataset's episodes with
:func:`~torchrl_il.policies.backbones.inputs.shift_in_episode`, so both agree.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_il import keys
from torchrl_il.policies.backbones.inputs import (
    LearnerInputs,
    add_previous_action,
    episode_positions,
    shift_in_episode,
)

__all__ = ["FEATURES", "HISTORY", "WindowBackbone"]

#: The entry a backbone writes and the policy head reads.
FEATURES = "features"
#: Where a history window is kept while acting.
HISTORY = ("policy_state", "history")


class WindowBackbone(TensorDictModuleBase):
    """Writes ``"features"``: the learner's inputs over the last ``length`` steps, flattened.

    Args:
        inputs: what the learner sees at each step.

    Keyword Args:
        length: the window length k (1: the current inputs only).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> backbone = WindowBackbone(LearnerInputs(3, 1), length=2)
        >>> td = TensorDict({"observation": torch.ones(4, 3), "is_init": torch.ones(4, 1, dtype=torch.bool)}, [4])
        >>> backbone(td)["features"][0].tolist()
        [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    """

    #: Trained on independent transitions (features precomputed), not on sequences.
    recurrent = False

    def __init__(self, inputs: LearnerInputs, *, length: int = 1) -> None:
        super().__init__()
        if length < 1:
            raise ValueError(f"history length must be at least 1, got {length}")
        self.inputs = inputs
        self.length = length
        self.in_keys = list(inputs.in_keys) + ([keys.IS_INIT, HISTORY] if length > 1 else [])
        self.out_keys = [FEATURES] + ([(keys.NEXT, *HISTORY)] if length > 1 else [])

    @property
    def feature_dim(self) -> int:
        return self.length * self.inputs.dim

    def feature_action_mask(self) -> torch.Tensor:
        """``[feature_dim]``: True on the entries that hold a previous action."""
        return self.inputs.action_mask().repeat(self.length)

    def make_primer(self) -> list:
        primers = self.inputs.env_transforms()
        if self.length > 1:
            spec = Composite({HISTORY[0]: Composite({HISTORY[1]: Unbounded(shape=(self.length, self.inputs.dim))})})
            primers.append(TensorDictPrimer(spec, expand_specs=True))
        return primers

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = self.inputs(tensordict)
        if self.length == 1:
            tensordict.set(FEATURES, x)
            return tensordict
        batch = x.shape[:-1]
        window = tensordict.get(HISTORY, None)
        if window is None:
            window = x.new_zeros(*batch, self.length, x.shape[-1])
        else:
            is_init = tensordict.get(keys.IS_INIT, None)
            if is_init is not None:
                window = torch.where(is_init.reshape(*batch, 1, 1), torch.zeros((), dtype=window.dtype), window)
        window = torch.cat([window[..., 1:, :], x.unsqueeze(-2)], -2)
        tensordict.set((keys.NEXT, *HISTORY), window)
        tensordict.set(FEATURES, window.flatten(-2))
        return tensordict

    def prepare(self, data: TensorDictBase) -> TensorDictBase:
        """A shallow copy of flat transitions (ordered by episode and time) with ``"features"``."""
        data = data.copy()
        position = episode_positions(data)
        if self.inputs.previous_action:
            add_previous_action(data, position)
        x = self.inputs(data)
        frames = [shift_in_episode(x, position, self.length - 1 - j) for j in range(self.length)]
        data.set(FEATURES, torch.cat(frames, -1))
        return data

    def extra_repr(self) -> str:
        return f"length={self.length}, inputs={self.inputs.describe()}"
