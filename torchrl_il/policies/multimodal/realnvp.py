"""A conditional RealNVP flow over the action, squashed by tanh onto the bounds."""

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
from torchrl_il.policies.multimodal.base import MultimodalPolicy, best_of
from torchrl_il.policies.networks import ACTIVATIONS

__all__ = ["RealNVPPolicy", "make_realnvp_policy"]

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
_LOG_2 = math.log(2.0)


def _tanh_log_det(y: torch.Tensor) -> torch.Tensor:
    """``log |d tanh(y) / dy|`` elementwise, in the overflow-free form of ``TanhTransform``."""
    return 2.0 * (_LOG_2 - y - F.softplus(-2.0 * y))


class RealNVPPolicy(MultimodalPolicy):
    """A conditional RealNVP (Dinh et al., "Density estimation using Real NVP", 2017).

    Noise ``z ~ N(0, I_d)`` goes through ``num_couplings`` affine couplings, then a
    tanh onto the unit box: ``u = tanh(f_K(... f_1(z)))``. Coupling ``k`` keeps the
    dimensions of its mask and moves the others,
    ``x' = m * x + (1 - m) * (x * exp(s) + t)`` with ``s, t = net_k([m * x, h(o)])``,
    where ``h`` is a trunk over the normalized observation shared by the couplings
    and ``s = max_log_scale * tanh(raw / max_log_scale)`` keeps every step's
    log-scale bounded. The masks alternate between the even and the odd dimensions,
    so with two couplings or more every dimension is moved. The log-likelihood is
    exact: the base density, the couplings' ``-sum s`` and the tanh's
    log-determinant, computed by inverting the map (``atanh``, then the couplings
    in reverse); the density is zero on the bounds themselves.

    With a one-dimensional action there is nothing to couple: every mask is empty,
    so each coupling is an elementwise affine map whose scale and shift depend on
    the observation only, and the head reduces to a Gaussian whose mean and scale
    depend on the observation, squashed by tanh (a unimodal head, like
    :func:`~torchrl_il.policies.make_gaussian_policy`).

    Acting takes the best of ``num_action_samples`` samples by log-likelihood,
    scored on the way forward (no inversion of saturated samples).

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.
        trunk: maps the normalized observation ``[*B, obs_dim]`` to features ``[*B, F]``.
        couplings: one network per coupling, mapping ``[*B, act_dim + F]`` to
            ``[*B, 2 * act_dim]`` (the raw log-scales, then the shifts).

    Keyword Args:
        max_log_scale: bound on each coupling's log-scale.
        num_action_samples: N of the best-of-N acting rule.
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_realnvp_policy(
        ...     Unbounded(shape=(4,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,), coupling_cells=(16,))
        >>> action = policy.sample(torch.zeros(3, 4))
        >>> policy.log_prob(torch.zeros(3, 4), action).shape
        torch.Size([3])
    """

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        trunk: nn.Module,
        couplings: Sequence[nn.Module],
        *,
        max_log_scale: float = 2.0,
        num_action_samples: int = 32,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__(
            observation_spec,
            action_spec,
            num_action_samples=num_action_samples,
            observation_key=observation_key,
            action_key=action_key,
        )
        d = self.act_dim
        if len(couplings) < (2 if d > 1 else 1):
            raise ValueError(
                f"num_couplings must be at least {2 if d > 1 else 1} for a {d}-dimensional action, "
                f"got {len(couplings)}"
            )
        if not max_log_scale > 0:
            raise ValueError(f"max_log_scale must be positive, got {max_log_scale}")
        self.trunk = trunk
        self.couplings = nn.ModuleList(couplings)
        self.max_log_scale = max_log_scale
        parity = torch.arange(d)
        masks = [
            ((parity + k) % 2 == 0).float() if d > 1 else torch.zeros(d)
            for k in range(len(couplings))
        ]
        self.register_buffer("masks", torch.stack(masks), persistent=False)

    def _scale_shift(
        self, k: int, x: torch.Tensor, context: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        mask = self.masks[k]
        raw_scale, shift = self.couplings[k](torch.cat([x * mask, context], dim=-1)).chunk(2, dim=-1)
        log_scale = self.max_log_scale * torch.tanh(raw_scale / self.max_log_scale)
        return log_scale * (1 - mask), shift * (1 - mask)

    def flow_forward(self, obs: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Maps noise to the unit box: ``(u [*B, d], log |det du/dz| [*B])``.

        Args:
            obs: normalized observations ``[*B', obs_dim]``, ``*B'`` broadcastable to ``*B``.
            z: base noise ``[*B, d]``.
        """
        context = self.trunk(obs).expand(*z.shape[:-1], -1)
        x, log_det = z, z.new_zeros(z.shape[:-1])
        for k in range(len(self.couplings)):
            log_scale, shift = self._scale_shift(k, x, context)
            x = x * log_scale.exp() + shift
            log_det = log_det + log_scale.sum(-1)
        return torch.tanh(x), log_det + _tanh_log_det(x).sum(-1)

    def flow_inverse(self, obs: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Maps unit-box actions (strictly inside) to noise: ``(z [*B, d], log |det du/dz| [*B])``."""
        batch = torch.broadcast_shapes(obs.shape[:-1], u.shape[:-1])
        u = u.expand(*batch, -1)
        context = self.trunk(obs).expand(*batch, -1)
        x = torch.atanh(u)
        log_det = _tanh_log_det(x).sum(-1)
        for k in reversed(range(len(self.couplings))):
            log_scale, shift = self._scale_shift(k, x, context)
            x = (x - shift) * (-log_scale).exp()
            log_det = log_det + log_scale.sum(-1)
        return x, log_det

    def noise_to_action(self, observation: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """The action (task units) that base noise ``[*B, d]`` maps to at ``observation``."""
        u, _ = self.flow_forward(self.normalizer(observation), noise)
        return self.from_unit(u)

    @staticmethod
    def _base_log_prob(z: torch.Tensor) -> torch.Tensor:
        return (-0.5 * z.pow(2) - _HALF_LOG_2PI).sum(-1)

    def _log_prob_unit(self, obs: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        inside = u.abs() < 1.0
        z, log_det = self.flow_inverse(obs, torch.where(inside, u, torch.zeros_like(u)))
        log_p = self._base_log_prob(z) - log_det
        return torch.where(inside.all(-1), log_p, torch.full_like(log_p, -math.inf))

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        z = torch.randn(num_samples, *obs.shape[:-1], self.act_dim, device=obs.device)
        return self.flow_forward(obs, z)[0]

    def _act_unit(self, obs: torch.Tensor, latent: torch.Tensor | None) -> torch.Tensor:
        z = torch.randn(self.num_action_samples, *obs.shape[:-1], self.act_dim, device=obs.device)
        u, log_det = self.flow_forward(obs, z)
        return best_of(u, self._base_log_prob(z) - log_det)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, num_couplings={len(self.couplings)}"


def make_realnvp_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    num_couplings: int = 4,
    coupling_cells: Sequence[int] = (128, 128),
    max_log_scale: float = 2.0,
    num_action_samples: int = 32,
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> RealNVPPolicy:
    """A conditional RealNVP head: an observation trunk, affine couplings, a tanh.

    The trunk is an MLP over the normalized observation whose last hidden layer
    (``num_cells[-1]`` features) conditions every coupling. The couplings' last
    layers start at zero, so the untrained flow is the identity and the head starts
    as ``tanh(N(0, I))``.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths of the observation trunk (at least one).
        activation: hidden activation of the trunk and of the couplings.
        num_couplings: number of affine couplings (at least 2 for a multi-dimensional
            action, so that every dimension is moved).
        coupling_cells: hidden layer widths of each coupling's scale/shift network.
        max_log_scale: bound on each coupling's log-scale.
        num_action_samples: N of the best-of-N acting rule.
        observation_key: the entry read.
        action_key: the entry written.

    Returns:
        A :class:`RealNVPPolicy`, trained by
        :class:`~torchrl_il.objectives.realnvp.RealNVPLoss`.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_realnvp_policy(
        ...     Unbounded(shape=(5,)), Bounded(-1, 1, shape=(2,)), num_cells=(32,), coupling_cells=(32,))
        >>> policy(TensorDict({"observation": torch.zeros(4, 5)}, [4]))["action"].shape
        torch.Size([4, 2])
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}")
    if len(num_cells) < 1:
        raise ValueError("num_cells must name at least one layer: the trunk's last one is its features")
    if num_couplings < 1:
        raise ValueError(f"num_couplings must be at least 1, got {num_couplings}")
    obs_dim, act_dim = int(observation_spec.shape[-1]), int(action_spec.shape[-1])
    activation_class = ACTIVATIONS[activation]
    features = int(num_cells[-1])
    trunk = MLP(
        in_features=obs_dim,
        out_features=features,
        num_cells=list(num_cells[:-1]),
        activation_class=activation_class,
        activate_last_layer=True,
    )
    couplings = []
    for _ in range(num_couplings):
        net = MLP(
            in_features=act_dim + features,
            out_features=2 * act_dim,
            num_cells=list(coupling_cells),
            activation_class=activation_class,
        )
        last = net[-1]
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        couplings.append(net)
    return RealNVPPolicy(
        observation_spec,
        action_spec,
        trunk,
        couplings,
        max_log_scale=max_log_scale,
        num_action_samples=num_action_samples,
        observation_key=observation_key,
        action_key=action_key,
    )
