"""An autoregressive head: each action dimension a categorical over bins, given the earlier ones."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP

from torchrl_il import keys
from torchrl_il.policies.multimodal.base import MultimodalPolicy, best_of
from torchrl_il.policies.networks import ACTIVATIONS

__all__ = ["AutoregressivePolicy", "make_autoregressive_policy"]


class AutoregressivePolicy(MultimodalPolicy):
    """``p(a | o) = prod_d p(a_d | o, a_<d)``, each factor piecewise constant over equal bins.

    Every dimension of the unit box is cut into ``num_bins`` bins of width
    ``2 / num_bins``; ``a_d`` has the density ``pi_d(bin(a_d) | o, a_<d) / width``,
    uniform within its bin, so ``log p(a | o) = sum_d [log pi_d(bin(a_d)) - log width]``
    (the last bin is closed: ``a_d = 1`` lies in it; outside the box the density is
    zero). The factors condition on the *continuous* values of the earlier
    dimensions: the labels' in training, the sampled values (a bin, then a uniform
    draw inside it) when sampling, so that the second dimension of a sample follows
    the mode the first one chose. One shared network scores every dimension: its
    input is ``[obs_n, a_<d zero-padded to d, one_hot(d)]``, so the likelihood of a
    batch is one forward pass over ``d`` copies of it, and sampling loops over the
    ``d`` dimensions only. Acting takes the best of ``num_action_samples`` samples by
    log-likelihood, at the centres of their bins (see :meth:`_act_unit`; in the spirit of the discretized autoregressive actions of
    Metz et al., "Discrete Sequential Prediction of Continuous Actions for Deep
    RL", 2017).

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.
        network: maps ``[*B, obs_dim + 2 * act_dim]`` to the bins' logits ``[*B, num_bins]``.

    Keyword Args:
        num_bins: bins per action dimension.
        num_action_samples: N of the best-of-N acting rule.
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_autoregressive_policy(
        ...     Unbounded(shape=(4,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,), num_bins=8)
        >>> policy.sample(torch.zeros(3, 4), 5).shape
        torch.Size([5, 3, 2])
    """

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        network: nn.Module,
        *,
        num_bins: int = 33,
        num_action_samples: int = 32,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        if num_bins < 1:
            raise ValueError(f"num_bins must be at least 1, got {num_bins}")
        super().__init__(
            observation_spec,
            action_spec,
            num_action_samples=num_action_samples,
            observation_key=observation_key,
            action_key=action_key,
        )
        self.network = network
        self.num_bins = num_bins
        self.bin_width = 2.0 / num_bins
        self.register_buffer("bin_edges", torch.linspace(-1.0, 1.0, num_bins + 1), persistent=False)
        d = self.act_dim
        # Row j keeps the dimensions before j: the conditioning of dimension j.
        self.register_buffer("prefix_mask", torch.ones(d, d).tril(-1), persistent=False)
        self.register_buffer("dim_code", torch.eye(d), persistent=False)

    def bin_index(self, u: torch.Tensor) -> torch.Tensor:
        """The bin of each unit-box coordinate, the last bin closed at 1 (``long``, same shape)."""
        index = torch.floor((u + 1.0) / self.bin_width).long()
        return index.clamp(0, self.num_bins - 1)

    def _logits(self, obs: torch.Tensor, prefix: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        return self.network(torch.cat([obs, prefix, code.expand(*prefix.shape[:-1], -1)], dim=-1))

    def dequantize(self, u: torch.Tensor) -> torch.Tensor:
        """A uniform draw inside the bin of each coordinate: what sampling conditions on."""
        return -1.0 + self.bin_width * (self.bin_index(u) + torch.rand_like(u))

    def log_prob_dequantized(self, observation: torch.Tensor, action: torch.Tensor, *,
                             label_smoothing: float = 0.0) -> torch.Tensor:
        """``log p(a | o)`` with each factor conditioned on a uniform draw inside the earlier bins.

        The training objective: sampling conditions each dimension on a uniform value
        inside the earlier dimensions' sampled bins, so training conditions on the
        same, rather than on the labels' exact values. Labels that sit on a few
        values (an expert saturating at a fixed command) would otherwise leave the
        network conditioned at sampling time on values it never saw.

        With ``label_smoothing`` (in bins) above 0 each factor is instead the cross-entropy
        against the label smoothed over the bins (:meth:`soft_targets`): the
        distributional regression loss of Imani and White, "Improving Regression
        Performance with Distributional Losses" (2018). It gives the bins an order
        (a label near a bin's edge also teaches its neighbour), so the histogram of a
        unimodal target is unimodal rather than a few unrelated spikes; at zero it is
        the log-likelihood.
        """
        u = self.to_unit(action)
        log_det = self.half_width.log().sum()
        return self._log_prob_unit(self.normalizer(observation), u, prefix=self.dequantize(u),
                                   smoothing=label_smoothing) - log_det

    def soft_targets(self, u: torch.Tensor, smoothing: float) -> torch.Tensor:
        """``[*u.shape, num_bins]``: the mass of ``N(u, (smoothing * width)^2)`` in each bin, renormalized on the box."""
        normal = torch.distributions.Normal(u.unsqueeze(-1), smoothing * self.bin_width)
        mass = normal.cdf(self.bin_edges[1:]) - normal.cdf(self.bin_edges[:-1])
        return mass / mass.sum(-1, keepdim=True).clamp_min(1e-12)

    def _log_prob_unit(self, obs: torch.Tensor, u: torch.Tensor, prefix: torch.Tensor | None = None,
                       smoothing: float = 0.0) -> torch.Tensor:
        d = self.act_dim
        batch = torch.broadcast_shapes(obs.shape[:-1], u.shape[:-1])
        obs, u = obs.expand(*batch, -1), u.expand(*batch, -1)
        given = u if prefix is None else prefix.expand(*batch, -1)
        batch_ones = (1,) * (u.dim() - 1)
        prefix = given.unsqueeze(0) * self.prefix_mask.view(d, *batch_ones, d)  # [d, *B, d]
        code = self.dim_code.view(d, *batch_ones, d)
        logits = self._logits(obs.expand(d, *obs.shape), prefix, code)  # [d, *B, num_bins]
        if smoothing > 0:
            target = self.soft_targets(u.movedim(-1, 0), smoothing)  # [d, *B, num_bins]
            log_pi = (target * logits.log_softmax(-1)).sum(-1).sum(0)
        else:
            index = self.bin_index(u).movedim(-1, 0).unsqueeze(-1)  # [d, *B, 1]
            log_pi = logits.log_softmax(-1).gather(-1, index).squeeze(-1).sum(0)
        log_p = log_pi - d * math.log(self.bin_width)
        inside = ((u >= -1.0) & (u <= 1.0)).all(-1)
        return torch.where(inside, log_p, torch.full_like(log_p, -math.inf))

    def _draw(self, obs: torch.Tensor, num_samples: int, *, midpoints: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """``num_samples`` draws, dimension by dimension, and their log-probabilities of bins.

        Each dimension's value is a uniform draw inside its sampled bin, or, with
        ``midpoints``, the bin's centre; later dimensions condition on those values.
        """
        obs = obs.expand(num_samples, *obs.shape)
        u = obs.new_zeros(*obs.shape[:-1], self.act_dim)
        log_pi = obs.new_zeros(obs.shape[:-1])
        for j in range(self.act_dim):
            logits = self._logits(obs, u, self.dim_code[j]).log_softmax(-1)
            index = torch.distributions.Categorical(logits=logits).sample()
            log_pi = log_pi + logits.gather(-1, index.unsqueeze(-1)).squeeze(-1)
            offset = torch.full_like(u[..., j], 0.5) if midpoints else torch.rand_like(u[..., j])
            value = -1.0 + self.bin_width * (index + offset)
            u = u + value.unsqueeze(-1) * self.dim_code[j]
        return u, log_pi

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        return self._draw(obs, num_samples, midpoints=False)[0]

    def _act_unit(self, obs: torch.Tensor, latent: torch.Tensor | None) -> torch.Tensor:
        """The most probable of N bin sequences, acted at the bins' centres.

        The density is flat inside a bin, so the best of N samples is a choice of
        bins; where in the winning bins to act is a tie, broken at their centres
        (a uniform draw there would be a fixed offset of up to half a bin, since the
        deterministic rule draws from fixed noise). The sequences are drawn each
        dimension conditioned on the centres of the earlier ones, the values acted on.
        """
        return best_of(*self._draw(obs, self.num_action_samples, midpoints=True))

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, num_bins={self.num_bins}"


def make_autoregressive_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    num_bins: int = 33,
    num_action_samples: int = 32,
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> AutoregressivePolicy:
    """A discretized autoregressive head over a shared MLP.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths of the shared network.
        activation: hidden activation.
        num_bins: bins per action dimension, of equal widths over the bounds.
        num_action_samples: N of the best-of-N acting rule.
        observation_key: the entry read.
        action_key: the entry written.

    Returns:
        An :class:`AutoregressivePolicy`, trained by
        :class:`~torchrl_il.objectives.autoregressive.AutoregressiveLoss`.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_autoregressive_policy(
        ...     Unbounded(shape=(5,)), Bounded(-1, 1, shape=(2,)), num_cells=(32,))
        >>> policy(TensorDict({"observation": torch.zeros(4, 5)}, [4]))["action"].shape
        torch.Size([4, 2])
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}")
    if num_bins < 1:
        raise ValueError(f"num_bins must be at least 1, got {num_bins}")
    obs_dim, act_dim = int(observation_spec.shape[-1]), int(action_spec.shape[-1])
    network = MLP(
        in_features=obs_dim + 2 * act_dim,
        out_features=num_bins,
        num_cells=list(num_cells),
        activation_class=ACTIVATIONS[activation],
    )
    return AutoregressivePolicy(
        observation_spec,
        action_spec,
        network,
        num_bins=num_bins,
        num_action_samples=num_action_samples,
        observation_key=observation_key,
        action_key=action_key,
    )
