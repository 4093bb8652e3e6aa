"""The loss of the diffusion head: noise prediction (DDPM's simplified objective)."""

from __future__ import annotations

import torch

from torchrl_il.objectives.heads import HeadLoss
from torchrl_il.policies.multimodal.diffusion import DiffusionPolicy

__all__ = ["DiffusionLoss"]


class DiffusionLoss(HeadLoss):
    """``loss_bc = E_{t, eps} |eps - eps_theta(sqrt(alpha_bar_t) u + sqrt(1 - alpha_bar_t) eps, o, t)|^2``.

    The epsilon-prediction loss of Ho et al. (2020) and Chi et al. (2023), averaged over
    the batch and the action dimensions, with one timestep ``t`` (uniform) and one noise
    ``eps ~ N(0, I)`` per transition, on the label ``u`` mapped onto the unit box and
    the normalized observation (:meth:`~torchrl_il.policies.multimodal.DiffusionPolicy.denoising_terms`).
    It is what ``torchrl.objectives.DiffusionBCLoss`` computes (tested equal, the same
    draws in the same order). That module is not used itself: it runs the network with
    a container of the parameters of its own (``convert_to_functional``), which the
    trainer's compiled step, swapping the policy's parameters, does not reach (its step
    leaves the weights as they were), and it reads the label and the observation as
    they are stored, where every head here scores the label in the unit box on the
    normalized observation.

    ``"action_error"`` is, in evaluation mode (the trainer's validation), the mean
    absolute error of a DDIM sample against the label, as for the other heads; in
    training mode, where sampling (``ddim_steps`` forward passes) would cost twice the
    gradient step, the error of the clean action the noise prediction implies in one
    step from the noisy label (larger: at high noise levels little of the label is left).

    Args:
        actor_network: the :class:`~torchrl_il.policies.multimodal.DiffusionPolicy`.

    Keyword Args:
        label_margin: fraction of the half-range that labels are moved inside the bounds.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import make_diffusion_policy
        >>> policy = make_diffusion_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> out = DiffusionLoss(policy)(TensorDict({"observation": torch.zeros(8, 3),
        ...                                          "expert_action": torch.zeros(8, 2)}, [8]))
        >>> sorted(out.keys())
        ['action_error', 'loss_bc']
    """

    def __init__(self, actor_network: DiffusionPolicy, *, label_margin: float = 1e-3) -> None:
        super().__init__(actor_network, label_margin=label_margin)

    def terms(self, observation: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        policy = self.actor_network
        loss, clean_error = policy.denoising_terms(observation, action)
        if self.training:
            return {"loss_bc": loss, "action_error": clean_error}
        with torch.no_grad():
            sampled_error = (policy.sample(observation) - action).abs().mean()
        return {"loss_bc": loss, "action_error": sampled_error}

    def chunk_terms(self, observation: torch.Tensor, action: torch.Tensor, pad: torch.Tensor) -> dict[str, torch.Tensor]:
        """As :meth:`terms` for a head of ``k``-action chunks: both terms are averaged over the
        steps of each chunk whose label lies inside its episode (``pad`` False)."""
        policy = self.actor_network
        loss, clean_error = policy.denoising_terms(observation, action, pad=pad)
        if self.training:
            return {"loss_bc": loss, "action_error": clean_error}
        with torch.no_grad():
            sampled_error = policy.masked_mean((policy.sample(observation) - action).abs(), pad)
        return {"loss_bc": loss, "action_error": sampled_error}
