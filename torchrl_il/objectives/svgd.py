"""The loss of the SVGD latent head: amortized SVGD for the encoder, likelihood for the decoder."""

from __future__ import annotations

import torch

from torchrl_il.objectives.heads import HeadLoss
from torchrl_il.objectives.stein import median_bandwidth, svgd_direction
from torchrl_il.policies.multimodal.cvae import standard_normal_log_prob
from torchrl_il.policies.multimodal.svgd import SVGDPolicy

__all__ = ["SVGDLoss", "median_bandwidth", "svgd_direction"]


class SVGDLoss(HeadLoss):
    """Trains an :class:`~torchrl_il.policies.multimodal.SVGDPolicy`.

    For each transition the encoder proposes ``M`` particles ``z_m = g(o, a, noise_m)``.
    The target is the posterior ``log p(z | o, a) = log p(a | o, z) + log N(z; 0, I) + c``;
    its score is taken by autograd at the detached particles, the decoder held fixed.
    Two terms are minimized:

    * ``loss_encoder = -mean(z_m . phi(z_m))`` with ``phi`` the detached SVGD direction
      (:func:`~torchrl_il.objectives.stein.svgd_direction`): its gradient moves each
      particle along ``phi``, the amortized SVGD surrogate of Feng, Wang and Liu, 2017.
      ``phi`` leaves each particle's own term out (``leave_one_out=True``): the
      particles are independent draws of the encoder, and with the self term its
      fixed point is too narrow (the pooled particles of the toy of the tests have a
      standard deviation near 0.5 instead of the prior's 1, and the sampled mode
      weights drift toward one half);
    * ``loss_bc = -mean_m log p(a | o, z_m)`` at the detached particles: the decoder's
      maximum-likelihood step of a stochastic EM.

    Args:
        actor_network: the head.

    Keyword Args:
        label_margin: see :class:`~torchrl_il.objectives.HeadLoss`.
        bandwidth: the RBF kernel's bandwidth; ``None``: the median heuristic.

    Outputs ``"loss_bc"``, ``"loss_encoder"``, the detached ``"particle_spread"``
    (the particles' standard deviation within a transition, averaged over
    transitions and latent dimensions: how wide the posterior is drawn) and
    ``"action_error"``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import SVGDPolicy
        >>> policy = SVGDPolicy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> loss = SVGDLoss(policy)
        >>> out = loss(TensorDict({"observation": torch.zeros(8, 3), "expert_action": torch.zeros(8, 2)}, [8]))
        >>> sorted(out.keys())
        ['action_error', 'loss_bc', 'loss_encoder', 'particle_spread']
    """

    out_keys = ["loss_bc", "loss_encoder", "particle_spread", "action_error"]

    def __init__(
        self,
        actor_network: SVGDPolicy,
        *,
        label_margin: float = 1e-3,
        bandwidth: float | None = None,
    ) -> None:
        super().__init__(actor_network, label_margin=label_margin)
        if bandwidth is not None and bandwidth <= 0:
            raise ValueError(f"bandwidth must be positive, got {bandwidth}")
        self.bandwidth = bandwidth

    def terms(self, observation: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        policy = self.actor_network
        obs = policy.normalizer(observation).unsqueeze(-2)  # [*B, 1, o]
        u = policy.to_unit(action).unsqueeze(-2)  # [*B, 1, d]
        particles = policy._particles(obs.squeeze(-2), u.squeeze(-2))  # [*B, M, k]
        with torch.enable_grad():
            z = particles.detach().requires_grad_(True)
            log_likelihood = policy.decoder.log_prob(obs, z, u)  # [*B, M]
            # retain the graph: the same likelihood is the decoder's objective below
            (score,) = torch.autograd.grad(
                (log_likelihood + standard_normal_log_prob(z)).sum(), z, retain_graph=True
            )
        phi = svgd_direction(particles.detach(), score, self.bandwidth, leave_one_out=True)
        return {
            "loss_bc": -log_likelihood.mean(),
            "loss_encoder": -(particles * phi).sum(-1).mean(),
            "particle_spread": particles.detach().std(-2).mean(),
        }
