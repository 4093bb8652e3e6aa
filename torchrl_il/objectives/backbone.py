"""The loss of a policy with a backbone: the head's own loss, on the backbone's features.

For a history window the features are a function of the dataset (built once, by
:meth:`BackboneLoss.prepare`), so training samples independent transitions as for
any head. For a recurrent backbone the loss receives ``[slices, time]`` sequences,
runs the cell over them in recurrent mode, and scores every step with the head's
loss. Either way the head's loss is the one :func:`~torchrl_il.objectives.make_loss`
gives the head alone (and hands to this loss), so every head trains the same behind
every backbone.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.modules import set_recurrent_mode
from torchrl.objectives import LossModule

from torchrl_il import keys
from torchrl_il.policies.backbones import FEATURES, BackbonePolicy

__all__ = ["BackboneLoss"]


class BackboneLoss(LossModule):
    """Trains a :class:`~torchrl_il.policies.backbones.BackbonePolicy` with its head's loss.

    Args:
        actor_network: the policy.
        head_loss: the loss of ``actor_network.head`` alone; it is set to read the
            backbone's ``"features"``.

    Keyword Args:
        action_dropout: in training, the previous-action inputs of an example (all its
            frames, or a whole slice for a recurrent backbone) are zeroed with this
            probability, as at an episode's first step: a mitigation of copycat
            behaviour (Bansal et al., 2018, "ChauffeurNet": past-motion dropout).

    Attributes:
        sequence_length: steps per training slice (recurrent backbones), else ``None``.
        slice_from: where slices start, ``"random"`` or ``"episode_start"``.
    """

    out_keys = ["loss_bc", "action_error"]

    def __init__(self, actor_network: BackbonePolicy, head_loss: LossModule, *,
                 action_dropout: float = 0.0) -> None:
        super().__init__()
        if not 0 <= action_dropout < 1:
            raise ValueError(f"action_dropout must be in [0, 1), got {action_dropout}")
        self.actor_network = actor_network
        self.head_loss = head_loss
        if hasattr(self.head_loss.tensor_keys, "observation"):
            self.head_loss.set_keys(observation=FEATURES)
        self.action_dropout = action_dropout
        backbone = actor_network.backbone
        self.recurrent = backbone.recurrent
        self.sequence_length = backbone.sequence_length if self.recurrent else None
        self.slice_from = backbone.slice_from if self.recurrent else None
        if action_dropout and not backbone.inputs.previous_action:
            raise ValueError("action_dropout needs backbone.previous_action=true (there is no action to drop)")
        if not self.recurrent:
            self.register_buffer("_action_mask", backbone.feature_action_mask(), persistent=False)

    @property
    def in_keys(self):
        # A head of action chunks stands for its label by the chunk of labels and its mask.
        targets = list(getattr(self.head_loss, "target_keys", [keys.EXPERT_ACTION]))
        if not self.recurrent:
            return [*targets, FEATURES]
        inputs = self.actor_network.backbone.inputs.in_keys
        return list(dict.fromkeys([*targets, *inputs, keys.IS_INIT, keys.EPISODE, keys.STEP_COUNT]))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def prepare(self, data: TensorDictBase) -> TensorDictBase:
        """Adds the entries the loss reads to flat transitions ordered by episode and time
        (the backbone's, then the chunks of labels of a head of action chunks)."""
        data = self.actor_network.backbone.prepare(data)
        head_prepare = getattr(self.head_loss, "prepare", None)
        return head_prepare(data) if head_prepare is not None else data

    def fit_normalizers(self, data: TensorDictBase) -> None:
        self.actor_network.fit_normalizers(data)

    def _drop(self, batch: torch.Size) -> torch.Tensor:
        return torch.rand(batch) < self.action_dropout

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = tensordict.copy()  # shallow: the loss writes features or dropped inputs
        if not self.recurrent:
            if self.action_dropout and self.training:
                features = td.get(FEATURES)
                drop = self._drop(features.shape[:-1]).unsqueeze(-1) & self._action_mask
                td.set(FEATURES, torch.where(drop, torch.zeros((), dtype=features.dtype), features))
            return self.head_loss(td)
        if self.action_dropout and self.training:
            prev = td.get(keys.PREV_ACTION)
            drop = self._drop(prev.shape[:-2]).reshape(*prev.shape[:-2], 1, 1)
            td.set(keys.PREV_ACTION, torch.where(drop, torch.zeros((), dtype=prev.dtype), prev))
        with set_recurrent_mode(True):
            td = self.actor_network.backbone(td)
        return self.head_loss(td.reshape(-1))
