"""A conditional variational auto-encoder head: a latent picks the mode, a decoder the action.

The head models ``p(a | o) = E_{z ~ N(0, I)} p(a | o, z)`` (Sohn, Lee and Yan, 2015,
"Learning structured output representation using deep conditional generative
models"). It is trained by the evidence lower bound with an encoder ``q(z | o, a)``
(:class:`~torchrl_il.objectives.CVAELoss`) and acts by holding a latent drawn from
the prior for the whole episode, so that it commits to one mode instead of
averaging them.

The decoder :class:`LatentGaussianDecoder` is shared with the SVGD head.
"""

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

__all__ = ["CVAEPolicy", "LatentGaussianDecoder", "standard_normal_log_prob"]

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def standard_normal_log_prob(z: torch.Tensor) -> torch.Tensor:
    """``log N(z; 0, I)`` summed over the last dimension."""
    return -0.5 * z.pow(2).sum(-1) - z.shape[-1] * _HALF_LOG_2PI


def _check_common(latent_dim: int, scale_lb: float, activation: str) -> None:
    if latent_dim < 1:
        raise ValueError(f"latent_dim must be at least 1, got {latent_dim}")
    if scale_lb <= 0:
        raise ValueError(f"scale_lb must be positive, got {scale_lb}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}")


class LatentGaussianDecoder(nn.Module):
    """``p(u | o, z)``: a diagonal Gaussian in the unit box with mean ``tanh(mu(o, z))``.

    The mean is squashed so that the committed action (the mean) stays inside the
    box; the scale is learned, shared by all states and latents (the latent carries
    what varies), and kept above ``scale_lb``. The density is the plain Gaussian's,
    not renormalized to the box: it integrates to slightly less than one over the
    box, which changes no gradient direction and is the same density in the ELBO and
    in the importance-sampled likelihood.

    Args:
        obs_dim: size of the (normalized) observation.
        latent_dim: size of the latent.
        act_dim: size of the action.

    Keyword Args:
        num_cells: hidden layer widths of ``mu``.
        activation: hidden activation of ``mu``.
        scale_lb: lower bound on the scale, in the unit box.
        init_scale: the scale at initialization, in the unit box.

    Example:
        >>> decoder = LatentGaussianDecoder(3, 2, 1, num_cells=(16,))
        >>> decoder.log_prob(torch.zeros(4, 3), torch.randn(5, 4, 2), torch.zeros(4, 1)).shape
        torch.Size([5, 4])
    """

    def __init__(
        self,
        obs_dim: int,
        latent_dim: int,
        act_dim: int,
        *,
        num_cells: Sequence[int] = (256, 256),
        activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
        scale_lb: float = 1e-3,
        init_scale: float = 0.3,
    ) -> None:
        super().__init__()
        _check_common(latent_dim, scale_lb, activation)
        if init_scale <= scale_lb:
            raise ValueError(f"init_scale must exceed scale_lb={scale_lb}, got {init_scale}")
        self.net = MLP(
            in_features=obs_dim + latent_dim,
            out_features=act_dim,
            num_cells=list(num_cells),
            activation_class=ACTIVATIONS[activation],
        )
        # softplus^-1(init_scale - scale_lb)
        raw = math.log(math.expm1(init_scale - scale_lb))
        self.raw_scale = nn.Parameter(torch.full((act_dim,), raw))
        self.scale_lb = scale_lb

    def loc(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The mean ``tanh(mu(o, z))``; ``obs`` broadcasts against ``z``'s leading dims."""
        obs = obs.expand(*z.shape[:-1], obs.shape[-1])
        return torch.tanh(self.net(torch.cat([obs, z], -1)))

    def scale(self) -> torch.Tensor:
        """The scale per action dimension, ``[d]``."""
        return self.scale_lb + F.softplus(self.raw_scale)

    def log_prob(self, obs: torch.Tensor, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``log p(u | o, z)`` summed over the action dimensions; ``[*z.shape[:-1]]``."""
        scale = self.scale()
        return (
            -0.5 * ((u - self.loc(obs, z)) / scale).pow(2) - scale.log() - _HALF_LOG_2PI
        ).sum(-1)

    def sample(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """A draw of ``p(u | o, z)``, clipped to the unit box."""
        loc = self.loc(obs, z)
        return (loc + self.scale() * torch.randn_like(loc)).clamp(-1.0, 1.0)


class CVAEPolicy(MultimodalPolicy):
    """A conditional VAE over actions: encoder ``q(z | o, a)``, decoder ``p(a | o, z)``, prior ``N(0, I)``.

    Acting deterministically decodes the mean action of a latent drawn from the
    prior at the start of each episode and held until the next reset; plain
    sampling (the random interaction type, :meth:`sample`) draws a fresh latent and
    a Gaussian action every time. The likelihood has no closed form:
    :meth:`elbo` bounds it from below and :meth:`importance_log_likelihood`
    estimates it.

    Args:
        observation_spec: spec of the flat observation.
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths of the encoder and the decoder.
        activation: hidden activation.
        latent_dim: size of the latent.
        scale_lb: lower bound on the decoder's scale, in the unit box.
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = CVAEPolicy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> td = policy(TensorDict({"observation": torch.zeros(4, 3), "is_init": torch.ones(4, 1, dtype=torch.bool)}, [4]))
        >>> td["action"].shape, td["next", "policy_state", "latent"].shape
        (torch.Size([4, 2]), torch.Size([4, 2]))
        >>> policy.elbo(torch.zeros(4, 3), torch.zeros(4, 2)).shape
        torch.Size([4])
    """

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        *,
        num_cells: Sequence[int] = (256, 256),
        activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
        latent_dim: int = 2,
        scale_lb: float = 1e-3,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__(observation_spec, action_spec, observation_key=observation_key, action_key=action_key)
        _check_common(latent_dim, scale_lb, activation)
        self.latent_dim = latent_dim
        self.encoder = MLP(
            in_features=self.obs_dim + self.act_dim,
            out_features=2 * latent_dim,
            num_cells=list(num_cells),
            activation_class=ACTIVATIONS[activation],
        )
        self.decoder = LatentGaussianDecoder(
            self.obs_dim, latent_dim, self.act_dim, num_cells=num_cells, activation=activation, scale_lb=scale_lb
        )
        self._finish_keys()

    # -- the model, in the unit box on normalized observations -----------------------
    def _posterior(self, obs: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and scale of ``q(z | o, u)``, each ``[*B, k]``."""
        loc, raw = self.encoder(torch.cat([obs, u], -1)).chunk(2, -1)
        return loc, F.softplus(raw) + 1e-4

    def _decode_unit(self, obs: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        return self.decoder.loc(obs, latent)

    def _decoder_log_prob(self, obs: torch.Tensor, latent: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.decoder.log_prob(obs, latent, u)

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        z = torch.randn(num_samples, *obs.shape[:-1], self.latent_dim, device=obs.device)
        return self.decoder.sample(obs, z)

    # -- the bounds on the likelihood, in the task's units ---------------------------
    def elbo_terms(self, observation: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The reconstruction ``E_q log p(a | o, z)`` (one reparameterized draw) and ``KL(q || N(0, I))``.

        Returns:
            Two ``[*B]`` tensors; the reconstruction is a density of the action in the
            task's units.
        """
        obs, u = self.normalizer(observation), self.to_unit(action)
        loc, scale = self._posterior(obs, u)
        z = loc + scale * torch.randn_like(loc)
        reconstruction = self.decoder.log_prob(obs, z, u) - self.half_width.log().sum()
        kl = 0.5 * (loc.pow(2) + scale.pow(2) - 1).sum(-1) - scale.log().sum(-1)
        return reconstruction, kl

    def elbo(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The evidence lower bound on ``log p(a | o)`` (KL weight 1), one draw; ``[*B]``."""
        reconstruction, kl = self.elbo_terms(observation, action)
        return reconstruction - kl

    def importance_log_likelihood(
        self, observation: torch.Tensor, action: torch.Tensor, num_samples: int = 1000, *, chunk_size: int = 100
    ) -> torch.Tensor:
        """Importance-sampled estimate of ``log p(a | o)`` with ``q(z | o, a)`` as proposal; ``[*B]``.

        ``logsumexp_n [log p(a | o, z_n) + log N(z_n) - log q(z_n | o, a)] - log N``;
        its expectation lies between the ELBO and the true log-likelihood and tends to
        the latter as ``num_samples`` grows. The draws are taken ``chunk_size`` at a
        time to bound memory.
        """
        if num_samples < 1:
            raise ValueError(f"num_samples must be at least 1, got {num_samples}")
        obs, u = self.normalizer(observation), self.to_unit(action)
        loc, scale = self._posterior(obs, u)
        weights = []
        for start in range(0, num_samples, chunk_size):
            n = min(chunk_size, num_samples - start)
            eps = torch.randn(n, *loc.shape, device=loc.device)
            z = loc + scale * eps
            log_q = standard_normal_log_prob(eps) - scale.log().sum(-1)
            weights.append(self.decoder.log_prob(obs, z, u) + standard_normal_log_prob(z) - log_q)
        log_w = torch.cat(weights, 0)
        return torch.logsumexp(log_w, 0) - math.log(num_samples) - self.half_width.log().sum()

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, latent_dim={self.latent_dim}"
