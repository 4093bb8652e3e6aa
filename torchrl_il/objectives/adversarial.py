"""Terms of adversarial imitation's discriminators that TorchRL's ``GAILLoss`` does not have.

``GAILLoss`` takes the discriminator's probability ``D`` and, optionally, penalizes the
gradient of that probability. The sigmoid flattens where the discriminator is sure, so
a penalty on ``D`` vanishes exactly where the discriminator's logits (the learner's
reward) are steepest. :func:`logit_gradient_penalty` is the penalty of Gulrajani et al.
(2017), as used for discriminators by Kostrikov et al. (2019, DAC), on the logits:
``weight * E[(|grad_x logit(x)| - 1)^2]`` at points ``x`` mixed between expert and
learner inputs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

__all__ = ["logit_gradient_penalty"]


def logit_gradient_penalty(
    logits: Callable[..., torch.Tensor],
    expert: Sequence[torch.Tensor],
    learner: Sequence[torch.Tensor],
    *,
    weight: float = 1.0,
    mix: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """The two-sided gradient penalty on ``logits`` at mixtures of expert and learner inputs.

    Args:
        logits: ``logits(*inputs) -> [batch, 1]``, the discriminator before its sigmoid.
        expert: the expert's inputs, each ``[batch, d_i]``.
        learner: the learner's inputs, shaped as ``expert``.
        weight: the penalty's weight.
        mix: ``[batch, 1]`` mixing weights in ``[0, 1]`` (``x = mix * expert + (1 - mix) * learner``,
            the same for every input of a row); drawn uniformly from ``generator`` when omitted.
        generator: where ``mix`` is drawn from (torch's global generator when omitted).

    Returns:
        ``weight * mean((|grad|_2 - 1)^2)``, the norm taken over all the inputs of a row
        together; differentiable in the discriminator's parameters.

    Example:
        >>> import torch
        >>> linear = torch.nn.Linear(2, 1)
        >>> with torch.no_grad():
        ...     _ = linear.weight.copy_(torch.tensor([[3.0, 4.0]]))
        >>> logit_gradient_penalty(linear, [torch.zeros(5, 2)], [torch.ones(5, 2)], weight=0.5)
        tensor(8., grad_fn=<MulBackward0>)
    """
    if len(expert) != len(learner):
        raise ValueError(f"logit_gradient_penalty: {len(expert)} expert inputs, {len(learner)} learner inputs")
    batch = expert[0].shape[0]
    if mix is None:
        mix = torch.rand(batch, 1, generator=generator, dtype=expert[0].dtype)
    mixed = [(mix * e.detach() + (1 - mix) * l.detach()).requires_grad_(True) for e, l in zip(expert, learner)]
    with torch.enable_grad():
        out = logits(*mixed)
        grads = torch.autograd.grad(out.sum(), mixed, create_graph=True)
    norm = torch.cat([g.reshape(batch, -1) for g in grads], dim=-1).norm(2, dim=-1)
    return weight * ((norm - 1) ** 2).mean()
