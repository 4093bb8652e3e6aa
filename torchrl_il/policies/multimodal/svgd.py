"""A latent-variable head trained by amortized Stein variational gradient descent.

The model is the CVAE's, ``p(a | o) = E_{z ~ N(0, I)} p(a | o, z)``, but the posterior
over the latent is represented by particles instead of a Gaussian: an encoder
``g(o, a, noise)`` proposes ``M`` particles per transition and is trained to move
them along the SVGD direction toward ``p(z | o, a)``, which can be multimodal and
non-Gaussian (Feng, Wang and Liu, 2017, "Learning to draw samples with amortized
Stein variational gradient descent"; Liu and Wang, 2016). The decoder maximizes the
likelihood of the labels at the particles, a stochastic EM. Training is done by
:class:`~torchrl_il.objectives.SVGDLoss`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP

from torchrl_il import keys
from torchrl_il.policies.multimodal.base import MultimodalPolicy
from torchrl_il.policies.multimodal.cvae import LatentGaussianDecoder, _check_common
from torchrl_il.policies.networks import ACTIVATIONS

__all__ = ["MIN_PARTICLES", "SVGDPolicy"]

#: Fewer particles than this give a median bandwidth too noisy to track a posterior.
MIN_PARTICLES = 8


class SVGDPolicy(MultimodalPolicy):
    """Decoder ``p(a | o, z)`` with prior ``N(0, I)`` and an amortized particle posterior.

    Acting deterministically decodes the mean action of a latent drawn from the
    prior at the start of each episode and held until the next reset; plain
    sampling draws a fresh latent and a Gaussian action every time. The decoder is
    :class:`~torchrl_il.policies.multimodal.cvae.LatentGaussianDecoder` (mean
    ``tanh(mu(o, z))`` in the unit box, learned scale bounded below by ``scale_lb``).

    Args:
        observation_spec: spec of the flat observation.
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths of the encoder and the decoder.
        activation: hidden activation.
        latent_dim: size of the latent.
        num_particles: ``M``, the particles the encoder proposes per transition (at least
            8). With 8, the posteriors near the boundary between two modes are drawn
            coarsely and the mode weights of the fitted model vary from seed to seed
            (0.65 to 0.78 over six seeds for a true 0.7 on the two-mode toy of the
            tests); 16 pins them (0.69 to 0.75) for twice the cost of a step.
        encoder_noise_dim: size of the encoder's noise input; ``None``: ``latent_dim``.
        scale_lb: lower bound on the decoder's scale, in the unit box.
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = SVGDPolicy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> policy.posterior_particles(torch.zeros(5, 3), torch.zeros(5, 2)).shape
        torch.Size([5, 16, 2])
    """

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        *,
        num_cells: Sequence[int] = (256, 256),
        activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
        latent_dim: int = 2,
        num_particles: int = 16,
        encoder_noise_dim: int | None = None,
        scale_lb: float = 1e-3,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__(observation_spec, action_spec, observation_key=observation_key, action_key=action_key)
        _check_common(latent_dim, scale_lb, activation)
        if num_particles < MIN_PARTICLES:
            raise ValueError(f"num_particles must be at least {MIN_PARTICLES}, got {num_particles}")
        noise_dim = latent_dim if encoder_noise_dim is None else encoder_noise_dim
        if noise_dim < 1:
            raise ValueError(f"encoder_noise_dim must be at least 1, got {noise_dim}")
        self.latent_dim = latent_dim
        self.num_particles = num_particles
        self.encoder_noise_dim = noise_dim
        self.encoder = MLP(
            in_features=self.obs_dim + self.act_dim + noise_dim,
            out_features=latent_dim,
            num_cells=list(num_cells),
            activation_class=ACTIVATIONS[activation],
        )
        # A skip connection from the noise, initialized to (a slice of) the identity: the
        # first particles are draws of the prior, which is the posterior of an untrained
        # decoder, so the encoder starts spread over the whole latent space.
        self.noise_map = nn.Linear(noise_dim, latent_dim, bias=False)
        with torch.no_grad():
            self.noise_map.weight.copy_(torch.eye(latent_dim, noise_dim))
        self.decoder = LatentGaussianDecoder(
            self.obs_dim, latent_dim, self.act_dim, num_cells=num_cells, activation=activation, scale_lb=scale_lb
        )
        self._finish_keys()

    def _particles(self, obs: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The encoder's particles for normalized observations and unit actions, ``[*B, M, k]``."""
        batch, m = obs.shape[:-1], self.num_particles
        noise = torch.randn(*batch, m, self.encoder_noise_dim, device=obs.device)
        context = torch.cat([obs, u], -1).unsqueeze(-2).expand(*batch, m, -1)
        return self.noise_map(noise) + self.encoder(torch.cat([context, noise], -1))

    def posterior_particles(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Particles of ``p(z | o, a)`` proposed by the encoder, ``[*B, M, k]``."""
        return self._particles(self.normalizer(observation), self.to_unit(action))

    def _decode_unit(self, obs: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        return self.decoder.loc(obs, latent)

    def _decoder_log_prob(self, obs: torch.Tensor, latent: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.decoder.log_prob(obs, latent, u)

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        z = torch.randn(num_samples, *obs.shape[:-1], self.latent_dim, device=obs.device)
        return self.decoder.sample(obs, z)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, latent_dim={self.latent_dim}, num_particles={self.num_particles}"
