"""Action Chunking with Transformers (ACT): a conditional VAE over chunks of the next k actions.

The head is the model of Zhao et al. (2023, "Learning fine-grained bimanual manipulation
with low-cost hardware") on a state observation. A *style* latent ``z`` explains what
varies between the expert's chunks at the same state; the model has three parts:

* the CVAE encoder ``q(z | o, a_{t:t+k})``, a transformer encoder over the tokens
  ``[CLS, a_t, ..., a_{t+k-1}, o]`` whose CLS output gives the posterior's mean and
  log-variance (training only; the padded steps of a chunk that runs past its episode's
  end are masked out of its attention);
* a transformer encoder over the tokens ``[z, o]``: the latent's projection and the
  observation's features (an MLP of ``num_cells``, the state's counterpart of ACT's image
  backbone);
* a DETR-style transformer decoder: ``k`` learned queries attend to the encoder's output
  and each gives one action of the chunk.

It is trained by an L1 reconstruction of the chunk plus a KL-weighted prior match
(:class:`~torchrl_il.objectives.ACTLoss`), on actions mapped onto the unit box by the
bounds and the normalized observation, as ACT normalizes both.

Acting: deterministically (what evaluation and the DAgger collector use) the latent is
the prior's mean, ``z = 0``, ACT's own rule. Unlike a decoder that averages modes, this
one is conditioned on the latent during training and the KL term packs the posterior
around the prior's mean, so the zero latent decodes the expert's typical chunk. Sampling
(the random interaction type, ``eval.sample``) draws ``z ~ N(0, I)`` afresh for every
chunk planned. Dropout is a training regularizer only: acting always runs the network
in evaluation mode, so the deterministic chunk is a function of the observation.

What it takes from TorchRL: the network is ``torchrl.modules.models.ACTModel`` (its CVAE
encoder, latent projections, action queries, decoder and action head, with their
layout), extended by :class:`ACTNetwork` with the transformer encoder over ``[z, o]``
(``ACTModel`` hands the decoder the two tokens unencoded), an MLP of observation
features, a padding mask in the CVAE encoder and decoding from a given latent, which
sampling from the prior needs (``ACTModel`` decodes only the posterior's draw or
``z = 0``). Its forward keeps ``ACTModel``'s contract, so TorchRL's ``ACTLoss`` runs on
it (the tests check the two losses equal).

With ``chunk = k > 1`` the head writes the chunk flattened, ``[*B, k * d]`` (the
step-major layout of ``[*B, k, d]``), which
:class:`~torchrl_il.policies.ActionChunkPolicy` executes by receding horizon or by ACT's
temporal ensembling.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from typing import Literal

import torch
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP
from torchrl.modules.models import ACTModel

from torchrl_il import keys
from torchrl_il.policies.multimodal.base import MultimodalPolicy
from torchrl_il.policies.networks import ACTIVATIONS

__all__ = ["ACTNetwork", "ACTPolicy", "make_act_policy"]


def _check_sizes(hidden_dim: int, num_heads: int, encoder_layers: int, decoder_layers: int, feedforward_dim: int,
                 latent_dim: int, dropout: float, activation: str) -> None:
    if hidden_dim < 2 or hidden_dim % 2:
        raise ValueError(f"hidden_dim must be an even number of at least 2, got {hidden_dim}")
    if num_heads < 1 or hidden_dim % num_heads:
        raise ValueError(f"num_heads must be at least 1 and divide hidden_dim={hidden_dim}, got {num_heads}")
    for name, value in (("encoder_layers", encoder_layers), ("decoder_layers", decoder_layers),
                        ("feedforward_dim", feedforward_dim), ("latent_dim", latent_dim)):
        if value < 1:
            raise ValueError(f"{name} must be at least 1, got {value}")
    if not 0 <= dropout < 1:
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}")


class ACTNetwork(ACTModel):
    """TorchRL's ``ACTModel`` with ACT's transformer encoder over ``[z, o]`` and a decoder of any latent.

    Args:
        obs_dim: size of the (normalized) observation or features.
        action_dim: size of one action.
        chunk: ``k``, the actions of a chunk.

    Keyword Args:
        num_cells: hidden widths of the MLP giving the observation's token (empty: a
            linear projection, ``ACTModel``'s).
        activation: its hidden activation (the transformer layers use ReLU, as ACT's).
        hidden_dim: the transformer's width (even).
        num_heads: attention heads (dividing ``hidden_dim``).
        encoder_layers: depth of the CVAE encoder and of the encoder over ``[z, o]``.
        decoder_layers: depth of the action decoder.
        feedforward_dim: width of each transformer layer's feed-forward block.
        latent_dim: size of the style latent.
        dropout: dropout of the transformer layers.

    Example:
        >>> net = ACTNetwork(3, 2, 4, hidden_dim=16, num_heads=2, feedforward_dim=32)
        >>> mu, log_var = net.posterior(torch.zeros(5, 3), torch.zeros(5, 4, 2))
        >>> mu.shape, net.decode(torch.zeros(5, 3), torch.zeros(7, 5, 8)).shape
        (torch.Size([5, 8]), torch.Size([7, 5, 4, 2]))
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        chunk: int,
        *,
        num_cells: Sequence[int] = (128,),
        activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
        hidden_dim: int = 64,
        num_heads: int = 4,
        encoder_layers: int = 1,
        decoder_layers: int = 1,
        feedforward_dim: int = 256,
        latent_dim: int = 8,
        dropout: float = 0.1,
    ) -> None:
        _check_sizes(hidden_dim, num_heads, encoder_layers, decoder_layers, feedforward_dim, latent_dim, dropout,
                     activation)
        if chunk < 1:
            raise ValueError(f"chunk must be at least 1, got {chunk}")
        super().__init__(obs_dim=obs_dim, action_dim=action_dim, chunk_size=chunk, hidden_dim=hidden_dim,
                         nheads=num_heads, num_encoder_layers=encoder_layers, num_decoder_layers=decoder_layers,
                         latent_dim=latent_dim, dropout=dropout, dim_feedforward=feedforward_dim)
        # The observation's features: an MLP in place of ACTModel's linear projection.
        self.obs_proj = MLP(in_features=obs_dim, out_features=hidden_dim, num_cells=list(num_cells),
                            activation_class=ACTIVATIONS[activation])
        # ACT's transformer encoder over [z, o], with a learned position per token.
        self.memory_pos = nn.Embedding(2, hidden_dim)
        layer = nn.TransformerEncoderLayer(d_model=hidden_dim, nhead=num_heads, dim_feedforward=feedforward_dim,
                                           dropout=dropout, batch_first=True)
        self.memory_encoder = nn.TransformerEncoder(layer, num_layers=encoder_layers, enable_nested_tensor=False)

    def posterior(
        self, observation: torch.Tensor, action_chunk: torch.Tensor, pad: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance of ``q(z | o, a)``, each ``[*B, latent_dim]``.

        Args:
            observation: ``[*B, obs_dim]``.
            action_chunk: ``[*B, chunk, action_dim]``.
            pad: ``[*B, chunk]``, True on the steps no token may attend to (past an
                episode's end); ``None``: none.
        """
        batch = observation.shape[:-1]
        n = math.prod(batch)
        obs_tok = self.obs_proj(observation.reshape(n, self.obs_dim)).unsqueeze(1)
        act_tok = self.action_proj(action_chunk.reshape(n, self.chunk_size, self.action_dim))
        cls_tok = self.cls_embed.weight.unsqueeze(0).expand(n, -1, -1)
        tokens = torch.cat([cls_tok, act_tok, obs_tok], 1)
        tokens = tokens + self.enc_pos[: tokens.shape[1]]
        mask = None
        if pad is not None:
            keep = torch.zeros(n, 1, dtype=torch.bool, device=pad.device)
            mask = torch.cat([keep, pad.reshape(n, self.chunk_size), keep], 1)
        out = self.cvae_encoder(tokens, src_key_padding_mask=mask)[:, 0]
        mu, log_var = self.latent_proj(out).chunk(2, -1)
        return mu.reshape(*batch, self.latent_dim), log_var.reshape(*batch, self.latent_dim)

    def decode(self, observation: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """The chunk ``[*L, chunk, action_dim]`` decoded from ``latent [*L, latent_dim]``.

        ``observation [*B, obs_dim]`` broadcasts against the latent's leading dims ``*L``
        (several latents per observation: ``*L = (N, *B)``).
        """
        lead = latent.shape[:-1]
        n = math.prod(lead)
        observation = observation.expand(*lead, self.obs_dim).reshape(n, self.obs_dim)
        memory = torch.stack([self.latent_out_proj(latent.reshape(n, self.latent_dim)), self.obs_proj(observation)], 1)
        memory = self.memory_encoder(memory + self.memory_pos.weight)
        queries = self.action_queries.weight.unsqueeze(0).expand(n, -1, -1)
        chunk = self.action_head(self.transformer_decoder(queries, memory))
        return chunk.reshape(*lead, self.chunk_size, self.action_dim)

    def forward(
        self, observation: torch.Tensor, action_chunk: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``ACTModel``'s contract: ``(chunk, mu, log_var)``, from a posterior draw given the
        expert's ``action_chunk``, else from ``z = 0`` (``mu`` and ``log_var`` then zero)."""
        batch = observation.shape[:-1]
        if action_chunk is None:
            mu = observation.new_zeros(*batch, self.latent_dim)
            log_var = observation.new_zeros(*batch, self.latent_dim)
            z = observation.new_zeros(*batch, self.latent_dim)
        else:
            mu, log_var = self.posterior(observation, action_chunk)
            z = mu + (0.5 * log_var).exp() * torch.randn_like(mu)
        return self.decode(observation, z), mu, log_var


@contextlib.contextmanager
def _evaluation_mode(module: nn.Module) -> Iterator[None]:
    """Within the block, ``module`` runs in evaluation mode (no dropout); its mode is restored after."""
    training = module.training
    module.train(False)
    try:
        yield
    finally:
        module.train(training)


class ACTPolicy(MultimodalPolicy):
    """ACT: a CVAE over the next ``chunk`` actions, acting from the prior's mean (or, sampling, a prior draw).

    Training (:meth:`cvae_terms`): the posterior ``q(z | o, a)`` of the label chunk, one
    reparameterized draw ``z``, the chunk decoded from it, its mean absolute error
    against the label (unit box, over the steps inside the episode) and ``KL(q || N(0,
    I))`` summed over the latent's dimensions, both batch-averaged.

    Acting: see the module's docstring; ``z = 0`` deterministically, ``z ~ N(0, I)``
    sampling, the network in evaluation mode either way, the chunk clipped to the
    bounds. There is no likelihood: :meth:`log_prob` raises.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.
        network: the :class:`ACTNetwork` (``obs_dim``, one action's size and ``chunk``
            matching).

    Keyword Args:
        chunk: the actions predicted at once (the head writes ``chunk * action_dim`` values).
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_act_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), chunk=4, hidden_dim=16,
        ...                          num_heads=2, feedforward_dim=32, action_key="action_chunk")
        >>> policy(TensorDict({"observation": torch.zeros(5, 3)}, [5]))["action_chunk"].shape
        torch.Size([5, 8])
        >>> policy.sample(torch.zeros(5, 3), 6).shape
        torch.Size([6, 5, 8])
    """

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        network: ACTNetwork,
        *,
        chunk: int = 1,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__(observation_spec, action_spec, observation_key=observation_key, action_key=action_key)
        if chunk < 1:
            raise ValueError(f"chunk must be at least 1, got {chunk}")
        if (network.obs_dim, network.action_dim, network.chunk_size) != (self.obs_dim, self.act_dim, chunk):
            raise ValueError(f"the network is for obs_dim={network.obs_dim}, action_dim={network.action_dim}, "
                             f"chunk={network.chunk_size}; the head has obs_dim={self.obs_dim}, "
                             f"action_dim={self.act_dim}, chunk={chunk}")
        self.chunk = chunk
        self.step_dim = self.act_dim
        if chunk > 1:
            # The chunk is flat, step-major: the bounds repeat step by step.
            self.act_dim *= chunk
            self.register_buffer("center", self.center.repeat(chunk), persistent=False)
            self.register_buffer("half_width", self.half_width.repeat(chunk), persistent=False)
        self.network = network
        #: Size of the style latent (the head holds none between steps: ``latent_dim`` stays 0).
        self.style_dim = network.latent_dim

    # -- the model, in the unit box on normalized observations -----------------------
    def _decode_unit(self, obs: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """The flat unit-box chunk decoded from ``latent [*L, style_dim]``, ``[*L, chunk * d]``."""
        return self.network.decode(obs, latent).flatten(-2)

    def _act(self, obs: torch.Tensor, latent: torch.Tensor | None) -> torch.Tensor:
        """The chunk decoded from the prior's mean, in the task's units."""
        with _evaluation_mode(self.network):
            z = obs.new_zeros(*obs.shape[:-1], self.style_dim)
            return self.from_unit(self._decode_unit(obs, z))

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        z = torch.randn(num_samples, *obs.shape[:-1], self.style_dim, device=obs.device)
        with _evaluation_mode(self.network):
            return self._decode_unit(obs, z).clamp(-1.0, 1.0)

    def cvae_terms(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        pad: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The L1 reconstruction, the KL term and, detached, the reconstruction's error in the task's units.

        Args:
            observation: ``[*B, obs_dim]``, in the task's units.
            action: ``[*B, chunk * action_dim]``, in the bounds.
            pad: ``[*B, chunk]``, True on the steps of a chunk whose label ran past the
                end of its episode: the encoder does not attend to them, they add nothing
                to the reconstruction, which is averaged over the other steps; ``None``:
                every step counts.
            noise: ``[*B, style_dim]``, the reparameterization's draw; ``N(0, I)`` if ``None``.

        Returns:
            Three scalars: the mean ``|u_hat - u|`` over the valid steps and the action
            dimensions (unit box), the batch mean of ``KL(q(z | o, a) || N(0, I))`` summed
            over the latent, and the mean absolute error of the reconstructed chunk,
            clipped to the bounds, in the task's units.
        """
        obs, u = self.normalizer(observation), self.to_unit(action)
        steps = u.unflatten(-1, (self.chunk, self.step_dim))
        mu, log_var = self.network.posterior(obs, steps, pad)
        if noise is None:
            noise = torch.randn_like(mu)
        z = mu + (0.5 * log_var).exp() * noise
        reconstructed = self._decode_unit(obs, z)
        error = (reconstructed - u).abs()
        kl = (-0.5 * (1 + log_var - mu.pow(2) - log_var.exp())).sum(-1).mean()
        with torch.no_grad():
            task_error = (reconstructed.clamp(-1.0, 1.0) - u).abs() * self.half_width
        if pad is None:
            return error.mean(), kl, task_error.mean()
        return self.masked_mean(error, pad), kl, self.masked_mean(task_error, pad)

    def masked_mean(self, values: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """The mean of ``values [*B, chunk * action_dim]`` over the steps where ``pad [*B, chunk]`` is False."""
        per_step = values.unflatten(-1, (self.chunk, -1)).mean(-1)
        valid = ~pad
        return torch.where(valid, per_step, torch.zeros((), dtype=per_step.dtype)).sum() / valid.sum()

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, style_dim={self.style_dim}" + (f", chunk={self.chunk}" if self.chunk > 1
                                                                          else "")


def make_act_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (128,),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    hidden_dim: int = 64,
    num_heads: int = 4,
    encoder_layers: int = 1,
    decoder_layers: int = 1,
    feedforward_dim: int = 256,
    latent_dim: int = 8,
    dropout: float = 0.1,
    chunk: int = 1,
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> ACTPolicy:
    """An ACT head with an :class:`ACTNetwork` of the given sizes (small by default: one layer of width 64 each).

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden widths of the observation's feature MLP.
        activation: its hidden activation.
        hidden_dim: the transformer's width (even).
        num_heads: attention heads (dividing ``hidden_dim``).
        encoder_layers: depth of the CVAE encoder and of the encoder over ``[z, o]``.
        decoder_layers: depth of the action decoder.
        feedforward_dim: width of each transformer layer's feed-forward block.
        latent_dim: size of the style latent.
        dropout: dropout of the transformer layers, in training only.
        chunk: the actions predicted at once (see :class:`ACTPolicy`).
        observation_key: the entry read.
        action_key: the entry written.

    Returns:
        An :class:`ACTPolicy`, trained by :class:`~torchrl_il.objectives.ACTLoss`.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_act_policy(Unbounded(shape=(5,)), Bounded(-1, 1, shape=(2,)), hidden_dim=16, num_heads=2)
        >>> policy.act(torch.zeros(4, 5)).shape
        torch.Size([4, 2])
    """
    obs_dim, act_dim = int(observation_spec.shape[-1]), int(action_spec.shape[-1])
    network = ACTNetwork(obs_dim, act_dim, chunk, num_cells=num_cells, activation=activation, hidden_dim=hidden_dim,
                         num_heads=num_heads, encoder_layers=encoder_layers, decoder_layers=decoder_layers,
                         feedforward_dim=feedforward_dim, latent_dim=latent_dim, dropout=dropout)
    return ACTPolicy(observation_spec, action_spec, network, chunk=chunk, observation_key=observation_key,
                     action_key=action_key)
