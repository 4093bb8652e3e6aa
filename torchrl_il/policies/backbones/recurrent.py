"""``backbone=lstm`` and ``backbone=gru``: TorchRL's recurrent modules in front of a head.

Acting, the module runs one step at a time and keeps its hidden state in the
TensorDict (``"recurrent_state_*"``), added to the environment by the primer TorchRL
builds for it and zeroed wherever ``"is_init"`` is set: the collectors carry it from
step to step, through resets in a batch of environments. Training, it runs over
``[slices, time]`` sequences in recurrent mode (``torchrl.modules.set_recurrent_mode``):
every slice starts from a zero hidden state (no hidden state is stored in a
dataset), and ``"is_init"`` inside a slice resets it again, so no state leaks from
one episode into the next.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.modules import GRUModule, LSTMModule

from torchrl_il import keys
from torchrl_il.policies.backbones.inputs import (
    LearnerInputs,
    add_previous_action,
    episode_positions,
)
from torchrl_il.policies.backbones.window import FEATURES
from torchrl_il.policies.networks import InputNormalizer

__all__ = ["RecurrentBackbone", "RECURRENT_INPUT"]

#: The normalized inputs the recurrent cell reads.
RECURRENT_INPUT = "recurrent_input"


class _Inputs(torch.nn.Module):
    def __init__(self, inputs: LearnerInputs) -> None:
        super().__init__()
        self.inputs = inputs
        self.normalizer = InputNormalizer(inputs.dim)

    def forward(self, observation: torch.Tensor, prev_action: torch.Tensor | None = None) -> torch.Tensor:
        return self.normalizer(self.inputs.combine(observation, prev_action))


class RecurrentBackbone(TensorDictModuleBase):
    """Writes ``"features"``: the hidden output of an LSTM or GRU over the learner's inputs.

    Args:
        inputs: what the learner sees at each step.

    Keyword Args:
        cell: ``"lstm"`` or ``"gru"``.
        hidden_size: the recurrent state size (also the feature size).
        num_layers: stacked recurrent layers.
        sequence_length: steps per training slice.
        slice_from: ``"random"`` (TorchRL's ``SliceSampler``: slices anywhere inside
            episodes) or ``"episode_start"`` (each slice is an episode's first
            ``sequence_length`` steps; for tasks whose first steps matter).
    """

    recurrent = True

    def __init__(
        self,
        inputs: LearnerInputs,
        *,
        cell: Literal["lstm", "gru"] = "lstm",
        hidden_size: int = 128,
        num_layers: int = 1,
        sequence_length: int = 32,
        slice_from: Literal["random", "episode_start"] = "random",
    ) -> None:
        super().__init__()
        if cell not in ("lstm", "gru"):
            raise ValueError(f"unknown recurrent cell {cell!r}; valid choices: lstm, gru")
        if slice_from not in ("random", "episode_start"):
            raise ValueError(f"unknown slice_from {slice_from!r}; valid choices: random, episode_start")
        if sequence_length < 1:
            raise ValueError(f"sequence_length must be at least 1, got {sequence_length}")
        self.inputs = inputs
        self.cell = cell
        self.hidden_size = hidden_size
        self.sequence_length = sequence_length
        self.slice_from = slice_from
        prepare = TensorDictModule(_Inputs(inputs), in_keys=list(inputs.in_keys), out_keys=[RECURRENT_INPUT])
        if cell == "lstm":
            rnn = LSTMModule(input_size=inputs.dim, hidden_size=hidden_size, num_layers=num_layers,
                             in_key=RECURRENT_INPUT, out_key=FEATURES, python_based=False,
                             default_recurrent_mode=False)
        else:
            rnn = GRUModule(input_size=inputs.dim, hidden_size=hidden_size, num_layers=num_layers,
                            in_key=RECURRENT_INPUT, out_key=FEATURES, python_based=False,
                            default_recurrent_mode=False)
        self.rnn = rnn
        self.module = TensorDictSequential(prepare, rnn)
        self.in_keys = list(dict.fromkeys([*inputs.in_keys, *rnn.in_keys]))
        self.out_keys = [RECURRENT_INPUT, *rnn.out_keys]

    @property
    def feature_dim(self) -> int:
        return self.hidden_size

    @property
    def normalizer(self) -> InputNormalizer:
        return self.module[0].module.normalizer

    @property
    def state_keys(self) -> list:
        """The hidden-state entries (never stored in a dataset)."""
        return [k for k in self.rnn.in_keys if k not in (RECURRENT_INPUT, keys.IS_INIT)]

    def make_primer(self) -> list:
        return [*self.inputs.env_transforms(), self.rnn.make_tensordict_primer()]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.module(tensordict)

    def prepare(self, data: TensorDictBase) -> TensorDictBase:
        """A shallow copy of flat transitions with what the recurrent inputs need."""
        data = data.copy()
        if self.inputs.previous_action:
            add_previous_action(data, episode_positions(data))
        return data

    def fit_normalizer(self, data: TensorDictBase) -> None:
        x = self.inputs(data)
        self.normalizer.fit(x)

    def extra_repr(self) -> str:
        return (f"cell={self.cell}, hidden_size={self.hidden_size}, sequence_length={self.sequence_length}, "
                f"slice_from={self.slice_from}, inputs={self.inputs.describe()}")
