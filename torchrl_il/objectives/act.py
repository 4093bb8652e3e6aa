"""The loss of the ACT head: L1 reconstruction of the action chunk plus a KL-weighted prior match."""

from __future__ import annotations

import torch

from torchrl_il.objectives.heads import HeadLoss
from torchrl_il.policies.multimodal.act import ACTPolicy

__all__ = ["ACTLoss"]


class ACTLoss(HeadLoss):
    """``loss_bc = mean |u_hat(o, z) - u| + kl_weight * KL(q(z | o, u) || N(0, I))``, ``z ~ q`` reparameterized.

    ACT's objective (Zhao et al., 2023): the chunk ``u`` of labels (in the unit box)
    reconstructed from one draw of the posterior, its mean absolute error over the
    chunk's steps inside the episode and the action dimensions, plus the KL divergence
    to the prior summed over the latent's dimensions, both batch-averaged
    (:meth:`~torchrl_il.policies.multimodal.ACTPolicy.cvae_terms`). The default weight,
    10, is ACT's: it packs the posterior around the prior's mean, which the head acts
    with. Without padded steps this is what ``torchrl.objectives.ACTLoss`` computes
    (tested equal). That module is not used itself: it runs the network with a
    container of the parameters of its own (``convert_to_functional``), which the
    trainer's compiled step, swapping the policy's parameters, does not reach, it has no
    padding mask, and it reads the label and the observation as they are stored, where
    every head here scores the label in the unit box on the normalized observation.

    ``"action_error"`` is, in evaluation mode (the trainer's validation), the mean
    absolute error of the deterministic chunk (from ``z = 0``) against the label, in the
    task's units, over the valid steps; in training mode, where that would cost another
    forward pass, the error of the reconstruction from the posterior's draw (smaller:
    the posterior has seen the label).

    Args:
        actor_network: the :class:`~torchrl_il.policies.multimodal.ACTPolicy`.

    Keyword Args:
        label_margin: fraction of the half-range that labels are moved inside the bounds.
        kl_weight: weight of the KL term, at least 0.

    Outputs ``"loss_bc"``, ``"action_error"`` and the detached ``"reconstruction"``
    (the L1 term) and ``"kl"``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import make_act_policy
        >>> policy = make_act_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), hidden_dim=16, num_heads=2)
        >>> out = ACTLoss(policy)(TensorDict({"observation": torch.zeros(8, 3), "expert_action": torch.zeros(8, 2)}, [8]))
        >>> sorted(out.keys())
        ['action_error', 'kl', 'loss_bc', 'reconstruction']
    """

    out_keys = ["loss_bc", "action_error", "reconstruction", "kl"]

    def __init__(self, actor_network: ACTPolicy, *, label_margin: float = 1e-3, kl_weight: float = 10.0) -> None:
        super().__init__(actor_network, label_margin=label_margin)
        if not kl_weight >= 0:
            raise ValueError(f"kl_weight must be at least 0, got {kl_weight}")
        self.kl_weight = kl_weight

    def terms(self, observation: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        return self._terms(observation, action, None)

    def chunk_terms(self, observation: torch.Tensor, action: torch.Tensor, pad: torch.Tensor) -> dict[str, torch.Tensor]:
        """As :meth:`terms` on ``k``-action chunks: the reconstruction and the action error are
        averaged over the steps of each chunk whose label lies inside its episode (``pad`` False)."""
        return self._terms(observation, action, pad)

    def _terms(self, observation: torch.Tensor, action: torch.Tensor,
               pad: torch.Tensor | None) -> dict[str, torch.Tensor]:
        policy = self.actor_network
        reconstruction, kl, error = policy.cvae_terms(observation, action, pad)
        if not self.training:
            with torch.no_grad():
                gap = (policy.act(observation) - action).abs()
                error = gap.mean() if pad is None else policy.masked_mean(gap, pad)
        return {"loss_bc": reconstruction + self.kl_weight * kl, "action_error": error,
                "reconstruction": reconstruction.detach(), "kl": kl.detach()}
