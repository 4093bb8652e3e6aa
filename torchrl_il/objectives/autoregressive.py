"""The loss of the autoregressive head."""

from __future__ import annotations

from torchrl_il.objectives.heads import MaximumLikelihoodLoss, register_head_loss
from torchrl_il.policies.multimodal.autoregressive import AutoregressivePolicy

__all__ = ["AutoregressiveLoss"]


@register_head_loss(AutoregressivePolicy)
class AutoregressiveLoss(MaximumLikelihoodLoss):
    """The negative log-likelihood of the label under the binned autoregressive density.

    Teacher forcing: each dimension's factor scores the label's bin, conditioned on a
    uniform draw inside the label's earlier bins (the values sampling conditions on;
    see :meth:`~torchrl_il.policies.multimodal.autoregressive.AutoregressivePolicy.log_prob_dequantized`),
    so all factors are scored in one pass.

    Args:
        actor_network: the :class:`~torchrl_il.policies.multimodal.autoregressive.AutoregressivePolicy`.

    Keyword Args:
        label_margin: fraction of the half-range that labels are moved inside the bounds.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import make_autoregressive_policy
        >>> policy = make_autoregressive_policy(
        ...     Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> batch = TensorDict({"observation": torch.zeros(8, 3), "expert_action": torch.zeros(8, 2)}, [8])
        >>> AutoregressiveLoss(policy)(batch)["loss_bc"].shape
        torch.Size([])
    """

    def terms(self, observation, action):
        return {"loss_bc": -self.actor_network.log_prob_dequantized(observation, action).mean()}
