"""The loss of the autoregressive head."""

from __future__ import annotations

from torchrl_il.objectives.heads import MaximumLikelihoodLoss
from torchrl_il.policies.multimodal.autoregressive import AutoregressivePolicy

__all__ = ["AutoregressiveLoss"]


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
        label_smoothing: the standard deviation, in bins, of a Gaussian around each label
            that spreads the training target over neighbouring bins; 0 trains on the
            label's bin alone, the plain likelihood, with which the head falls far short
            of the Gaussian head on reacher_hard (``docs/policies.md``).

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

    def __init__(self, actor_network: AutoregressivePolicy, *, label_margin: float = 1e-3,
                 label_smoothing: float = 2.0) -> None:
        super().__init__(actor_network, label_margin=label_margin)
        if not label_smoothing >= 0:
            raise ValueError(f"label_smoothing must be non-negative, got {label_smoothing}")
        self.label_smoothing = float(label_smoothing)

    def terms(self, observation, action):
        log_prob = self.actor_network.log_prob_dequantized(observation, action, label_smoothing=self.label_smoothing)
        return {"loss_bc": -log_prob.mean()}
