"""The loss of the conditional VAE head: the negative evidence lower bound."""

from __future__ import annotations

import torch

from torchrl_il.objectives.heads import HeadLoss
from torchrl_il.policies.multimodal.cvae import CVAEPolicy

__all__ = ["CVAELoss"]


class CVAELoss(HeadLoss):
    """``loss_bc = -E_q log p(a | o, z) + kl_weight * KL(q(z | o, a) || N(0, I))``, batch-averaged.

    With ``kl_weight = 1`` this is the negative ELBO (Kingma and Welling, 2014; Sohn
    et al., 2015); a smaller weight trades the prior match (how well sampling from
    the prior covers the data) for sharper reconstructions (Higgins et al., 2017).
    The default, 0.25, gives tighter posteriors, so that fewer prior latents decode
    between two modes of the expert.
    The expectation takes one reparameterized draw per transition.

    Args:
        actor_network: the :class:`~torchrl_il.policies.multimodal.CVAEPolicy`.

    Keyword Args:
        label_margin: see :class:`~torchrl_il.objectives.HeadLoss`.
        kl_weight: weight of the KL term (1: the ELBO).

    Outputs ``"loss_bc"`` and the detached batch means ``"kl"`` and
    ``"reconstruction"`` (a log-density in the task's units), plus ``"action_error"``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import CVAEPolicy
        >>> policy = CVAEPolicy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> loss = CVAELoss(policy, kl_weight=0.5)
        >>> out = loss(TensorDict({"observation": torch.zeros(8, 3), "expert_action": torch.zeros(8, 2)}, [8]))
        >>> sorted(out.keys())
        ['action_error', 'kl', 'loss_bc', 'reconstruction']
    """

    out_keys = ["loss_bc", "kl", "reconstruction", "action_error"]

    def __init__(self, actor_network: CVAEPolicy, *, label_margin: float = 1e-3, kl_weight: float = 0.25) -> None:
        super().__init__(actor_network, label_margin=label_margin)
        if kl_weight < 0:
            raise ValueError(f"kl_weight must be non-negative, got {kl_weight}")
        self.kl_weight = kl_weight

    def terms(self, observation: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        reconstruction, kl = self.actor_network.elbo_terms(observation, action)
        reconstruction, kl = reconstruction.mean(), kl.mean()
        return {
            "loss_bc": -reconstruction + self.kl_weight * kl,
            "kl": kl.detach(),
            "reconstruction": reconstruction.detach(),
        }
