"""A mixture of diagonal Gaussians over the action, its weights depending on the observation."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torch.nn import functional as F
from torchrl.data import TensorSpec
from torchrl.modules import MLP

from torchrl_il import keys
from torchrl_il.policies.multimodal.base import MultimodalPolicy
from torchrl_il.policies.networks import ACTIVATIONS

__all__ = ["MixtureOfGaussiansPolicy", "make_mog_policy"]

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class MixtureOfGaussiansPolicy(MultimodalPolicy):
    """``p(a | o) = sum_k w_k(o) N(a; mu_k(o), diag sigma_k(o)^2)`` in the unit box.

    The components are not squashed: the density is the mixture's over ``R^d``
    (that of ``torch.distributions.MixtureSameFamily`` with a ``Categorical`` over
    ``Independent(Normal, 1)`` components), computed in closed form by a
    log-sum-exp. Samples are drawn from that density; acting clamps onto the bounds.
    Acting deterministically commits to one mode: the mean of the component of
    largest weight at the observation, never the mixture's mean, which lies between
    the modes (Bishop, "Mixture Density Networks", 1994).

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.
        network: maps the normalized observation ``[*B, obs_dim]`` to
            ``[*B, num_components * (1 + 2 * act_dim)]``: the logits of the weights,
            then the means, then the pre-softplus scales.

    Keyword Args:
        num_components: K, the number of Gaussians.
        scale_lb: lower bound on each component's standard deviation (unit-box units).
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_mog_policy(Unbounded(shape=(4,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> policy.log_prob(torch.zeros(3, 4), torch.zeros(3, 2)).shape
        torch.Size([3])
    """

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        network: nn.Module,
        *,
        num_components: int = 5,
        scale_lb: float = 1e-3,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        if num_components < 1:
            raise ValueError(f"num_components must be at least 1, got {num_components}")
        if not scale_lb > 0:
            raise ValueError(f"scale_lb must be positive, got {scale_lb}")
        super().__init__(
            observation_spec, action_spec, observation_key=observation_key, action_key=action_key
        )
        self.network = network
        self.num_components = num_components
        self.scale_lb = scale_lb

    def mixture_parameters(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The logits ``[*B, K]``, means ``[*B, K, d]`` and scales ``[*B, K, d]`` (unit box).

        Args:
            obs: normalized observations ``[*B, obs_dim]``.
        """
        k, d = self.num_components, self.act_dim
        out = self.network(obs)
        logits, loc, scale = out.split([k, k * d, k * d], dim=-1)
        loc = loc.unflatten(-1, (k, d))
        scale = F.softplus(scale.unflatten(-1, (k, d))) + self.scale_lb
        return logits, loc, scale

    def _log_prob_unit(self, obs: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        logits, loc, scale = self.mixture_parameters(obs)
        z = (u.unsqueeze(-2) - loc) / scale
        component = (-0.5 * z.pow(2) - scale.log() - _HALF_LOG_2PI).sum(-1)  # [*B, K]
        return torch.logsumexp(component + logits.log_softmax(-1), dim=-1)

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        logits, loc, scale = self.mixture_parameters(obs)
        which = torch.distributions.Categorical(logits=logits).sample((num_samples,))  # [N, *B]
        index = which[..., None, None].expand(*which.shape, 1, self.act_dim)
        shape = (num_samples, *loc.shape)
        loc = loc.expand(shape).gather(-2, index).squeeze(-2)
        scale = scale.expand(shape).gather(-2, index).squeeze(-2)
        return loc + scale * torch.randn_like(loc)

    def _act_unit(self, obs: torch.Tensor, latent: torch.Tensor | None) -> torch.Tensor:
        logits, loc, _ = self.mixture_parameters(obs)
        index = logits.argmax(-1)[..., None, None].expand(*logits.shape[:-1], 1, self.act_dim)
        return loc.gather(-2, index).squeeze(-2).clamp(-1.0, 1.0)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, num_components={self.num_components}"


def make_mog_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    num_components: int = 5,
    scale_lb: float = 1e-3,
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> MixtureOfGaussiansPolicy:
    """A mixture-density head: an MLP over the normalized observation gives K Gaussians.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths.
        activation: hidden activation.
        num_components: K, the number of Gaussians.
        scale_lb: lower bound on each component's standard deviation, in units of
            the half-range of the action.
        observation_key: the entry read.
        action_key: the entry written.

    Returns:
        A :class:`MixtureOfGaussiansPolicy`, trained by
        :class:`~torchrl_il.objectives.mog.MoGLoss`.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_mog_policy(Unbounded(shape=(5,)), Bounded(-1, 1, shape=(2,)), num_cells=(32,))
        >>> policy(TensorDict({"observation": torch.zeros(4, 5)}, [4]))["action"].shape
        torch.Size([4, 2])
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}")
    if num_components < 1:
        raise ValueError(f"num_components must be at least 1, got {num_components}")
    obs_dim, act_dim = int(observation_spec.shape[-1]), int(action_spec.shape[-1])
    network = MLP(
        in_features=obs_dim,
        out_features=num_components * (1 + 2 * act_dim),
        num_cells=list(num_cells),
        activation_class=ACTIVATIONS[activation],
    )
    return MixtureOfGaussiansPolicy(
        observation_spec,
        action_spec,
        network,
        num_components=num_components,
        scale_lb=scale_lb,
        observation_key=observation_key,
        action_key=action_key,
    )
