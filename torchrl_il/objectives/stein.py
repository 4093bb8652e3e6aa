"""Stein variational gradient descent: the direction that moves particles toward a target.

Liu and Wang, 2016, "Stein variational gradient descent: a general purpose Bayesian
inference algorithm". The direction is the functional gradient, in the unit ball of
an RBF kernel's RKHS, that most decreases the KL divergence from the particles'
distribution to the target; it needs only the score ``grad log p`` at the particles.
"""

from __future__ import annotations

import math

import torch

__all__ = ["median_bandwidth", "svgd_direction"]


def median_bandwidth(particles: torch.Tensor) -> torch.Tensor:
    """The median heuristic ``h = med^2 / log(M)`` of each particle set, ``[*B]`` (detached).

    ``med`` is the median of the ``M (M - 1) / 2`` distances between distinct
    particles, so that ``sum_k k(z_k, z_j) ~ M * exp(-med^2 / h) = 1``: each particle
    weighs about as much as the rest put together.

    Args:
        particles: ``[*B, M, k]`` with ``M >= 2``.
    """
    m = particles.shape[-2]
    if m < 2:
        raise ValueError(f"the median bandwidth needs at least 2 particles, got {m}")
    z = particles.detach()
    dist = torch.cdist(z, z)  # [*B, M, M]
    rows, cols = torch.triu_indices(m, m, offset=1, device=z.device)
    med = dist[..., rows, cols].median(-1).values
    return (med.pow(2) / math.log(m)).clamp_min(1e-8)


def svgd_direction(
    particles: torch.Tensor,
    grad_log_p: torch.Tensor,
    bandwidth: float | torch.Tensor | None = None,
    *,
    leave_one_out: bool = False,
) -> torch.Tensor:
    """The SVGD update direction of each particle, vectorized over leading batch dimensions.

    ``phi(z_j) = (1/M) sum_k [k(z_k, z_j) grad log p(z_k) + grad_{z_k} k(z_k, z_j)]`` with
    the RBF kernel ``k(x, y) = exp(-||x - y||^2 / h)``. The first term moves particles
    up the target's density, the second pushes them apart. ``particles + step * phi``
    is one SVGD step.

    Args:
        particles: ``[*B, M, k]``, ``M`` particles of dimension ``k`` per batch element.
        grad_log_p: the target's score at the particles, same shape.
        bandwidth: ``h``; a float, a ``[*B]`` tensor, or ``None`` for the median
            heuristic of :func:`median_bandwidth` (detached).
        leave_one_out: drop the ``k = j`` term and average over the ``M - 1`` others.
            For particles that are fresh independent draws of a sampler (amortized
            SVGD), the self term ``grad log p(z_j) / M`` is an attraction that no
            repulsion balances (``grad k(z, z) = 0``), so the sampler's fixed point is
            narrower than the target (a standard-normal target ends near std 0.6 with
            ``M = 8``); without it the expected direction vanishes exactly when the
            draws follow the target (Stein's identity).

    Returns:
        ``phi``, ``[*B, M, k]`` (the median bandwidth is held fixed under autograd).

    Example:
        >>> z = torch.randn(100, 1)
        >>> for _ in range(300):
        ...     z = z + 0.5 * svgd_direction(z, -(z - 3.0))  # target N(3, 1)
        >>> bool(abs(z.mean() - 3.0) < 0.1 and abs(z.std() - 1.0) < 0.1)
        True
    """
    if particles.shape != grad_log_p.shape:
        raise ValueError(f"particles {tuple(particles.shape)} and grad_log_p {tuple(grad_log_p.shape)} differ in shape")
    if particles.dim() < 2:
        raise ValueError(f"particles must be [*B, M, k], got shape {tuple(particles.shape)}")
    m = particles.shape[-2]
    if m == 1:  # the kernel is 1 and its gradient 0: plain gradient ascent
        return grad_log_p
    if bandwidth is None:
        h = median_bandwidth(particles)
    else:
        h = torch.as_tensor(bandwidth, dtype=particles.dtype, device=particles.device)
        if (h <= 0).any():
            raise ValueError(f"bandwidth must be positive, got {bandwidth}")
    h = h.reshape(*h.shape, 1, 1)
    diff = particles.unsqueeze(-2) - particles.unsqueeze(-3)  # [*B, M, M, k]: z_j - z_k
    kernel = torch.exp(-diff.pow(2).sum(-1) / h)  # [*B, M, M], symmetric
    if leave_one_out:
        kernel = kernel * (1 - torch.eye(m, dtype=kernel.dtype, device=kernel.device))
    attraction = kernel @ grad_log_p  # sum_k k(z_j, z_k) grad log p(z_k)
    repulsion = (2.0 / h) * (kernel.unsqueeze(-1) * diff).sum(-2)  # sum_k grad_{z_k} k(z_k, z_j)
    return (attraction + repulsion) / (m - 1 if leave_one_out else m)
