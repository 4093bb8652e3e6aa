"""Restarting the random streams that a policy keeps of its own.

A head that draws from a generator of its own while it acts (the diffusion head's
noise, held per episode) defines ``reseed(seed)``. Its generator otherwise keeps
advancing from episode to episode, so two evaluations of the same weights would draw
different numbers and a resumed run would not replay the one it resumes. Evaluation
calls :func:`reseed` with the evaluation seed and each round's collection with a seed
of the round (:mod:`torchrl_il.collectors.rounds`), so the same weights on the same
seeds act the same.
"""

from __future__ import annotations

from collections.abc import Callable

from torch import nn

__all__ = ["reseed", "reseed_hooks"]


def reseed_hooks(module: nn.Module) -> list[Callable[[int], None]]:
    """The ``reseed`` method of ``module`` and of each submodule that defines one."""
    return [sub.reseed for sub in module.modules() if callable(getattr(sub, "reseed", None))]


def reseed(module: nn.Module, seed: int) -> int:
    """Restarts every generator ``module`` holds through a ``reseed`` hook from ``seed``.

    Args:
        module: a policy (or a module holding one, as the expert/learner mixture).
        seed: the seed every hook receives.

    Returns:
        How many hooks were called (0: the module draws nothing of its own).

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies.multimodal import make_diffusion_policy
        >>> policy = make_diffusion_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(8,))
        >>> first = policy.initial_latent(torch.zeros(4, 3))
        >>> reseed(policy, 0)
        1
        >>> torch.equal(policy.initial_latent(torch.zeros(4, 3)), first)
        True
    """
    hooks = reseed_hooks(module)
    for hook in hooks:
        hook(seed)
    return len(hooks)
