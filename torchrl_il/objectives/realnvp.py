"""The loss of the RealNVP flow head."""

from __future__ import annotations

from torchrl_il.objectives.heads import MaximumLikelihoodLoss

__all__ = ["RealNVPLoss"]


class RealNVPLoss(MaximumLikelihoodLoss):
    """The flow's exact negative log-likelihood of the label (change of variables, tanh included).

    The labels are moved ``label_margin`` inside the bounds first: the tanh puts
    no density on the bounds themselves.

    Args:
        actor_network: the :class:`~torchrl_il.policies.multimodal.realnvp.RealNVPPolicy`.

    Keyword Args:
        label_margin: fraction of the half-range that labels are moved inside the bounds.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import make_realnvp_policy
        >>> policy = make_realnvp_policy(
        ...     Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,), coupling_cells=(16,))
        >>> batch = TensorDict({"observation": torch.zeros(8, 3), "expert_action": torch.ones(8, 2)}, [8])
        >>> bool(RealNVPLoss(policy)(batch)["loss_bc"].isfinite())
        True
    """
