"""The loss of the mixture-of-Gaussians head."""

from __future__ import annotations

import torch

from torchrl_il.objectives.heads import MaximumLikelihoodLoss

__all__ = ["MoGLoss"]


class MoGLoss(MaximumLikelihoodLoss):
    """The mixture's exact negative log-likelihood of the label.

    ``"action_error"`` is the error of the committed action (the mean of the
    heaviest component), the action the head takes when it is evaluated.

    Args:
        actor_network: the :class:`~torchrl_il.policies.multimodal.mog.MixtureOfGaussiansPolicy`.

    Keyword Args:
        label_margin: fraction of the half-range that labels are moved inside the bounds.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import make_mog_policy
        >>> policy = make_mog_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> batch = TensorDict({"observation": torch.zeros(8, 3), "expert_action": torch.zeros(8, 2)}, [8])
        >>> sorted(MoGLoss(policy)(batch).keys())
        ['action_error', 'loss_bc']
    """

    def terms(self, observation: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        out = super().terms(observation, action)
        with torch.no_grad():
            out["action_error"] = (self.actor_network.act(observation) - action).abs().mean()
        return out
