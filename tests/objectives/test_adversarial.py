"""The gradient penalty on a discriminator's logits, against hand-computed values."""

import pytest
import torch

from torchrl_il.objectives import logit_gradient_penalty


def _linear(weights):
    linear = torch.nn.Linear(len(weights), 1)
    with torch.no_grad():
        linear.weight.copy_(torch.tensor([weights]))
        linear.bias.fill_(0.7)
    return linear


def test_a_linear_discriminator_is_penalized_by_its_weight_norm():
    # logits = w . x + b: the gradient is w at every point, |w| = 5, so the penalty is weight * (5 - 1)^2.
    linear = _linear([3.0, 4.0])
    gen = torch.Generator().manual_seed(0)
    penalty = logit_gradient_penalty(linear, [torch.randn(16, 2, generator=gen)], [torch.randn(16, 2, generator=gen)],
                                     weight=0.5, generator=gen)
    assert penalty.item() == pytest.approx(0.5 * 16)
    # Differentiable in the discriminator: d/dw (|w| - 1)^2 = 2 (|w| - 1) w / |w|.
    penalty.backward()
    torch.testing.assert_close(linear.weight.grad, 0.5 * 2 * 4 * torch.tensor([[0.6, 0.8]]))
    assert linear.bias.grad is None or linear.bias.grad.abs().max() == 0


def test_the_norm_is_over_all_inputs_of_a_row():
    # Two inputs (observation, action) with weights (1, 2) and (2,): |grad| = 3, penalty (3 - 1)^2 = 4.
    linear = _linear([1.0, 2.0, 2.0])

    def logits(observation, action):
        return linear(torch.cat([observation, action], -1))

    penalty = logit_gradient_penalty(logits, [torch.zeros(4, 2), torch.zeros(4, 1)],
                                     [torch.ones(4, 2), torch.ones(4, 1)])
    assert penalty.item() == pytest.approx(4.0)


def test_the_penalty_is_taken_at_the_mixed_points():
    # logits = |x|^2, gradient 2x. Row 1: mix 1 -> x = (1, 0), |grad| = 2 -> 1. Row 2: mix 0.5 ->
    # x = (0, 2), |grad| = 4 -> 9. Mean 5, weight 2 -> 10.
    expert = torch.tensor([[1.0, 0.0], [0.0, 3.0]])
    learner = torch.tensor([[0.0, 0.0], [0.0, 1.0]])
    penalty = logit_gradient_penalty(lambda x: (x**2).sum(-1, keepdim=True), [expert], [learner],
                                     weight=2.0, mix=torch.tensor([[1.0], [0.5]]))
    assert penalty.item() == pytest.approx(10.0)


def test_the_penalty_is_on_the_logits_not_the_probability():
    # A sigmoid flattens the gradient: the same linear discriminator through a sigmoid, far from
    # its boundary, has a gradient near 0 and a penalty near weight * 1.
    linear = _linear([3.0, 4.0])
    far = [torch.full((8, 2), 10.0)]
    on_logits = logit_gradient_penalty(linear, far, far)
    on_probability = logit_gradient_penalty(lambda x: torch.sigmoid(linear(x)), far, far)
    assert on_logits.item() == pytest.approx(16.0)
    assert on_probability.item() == pytest.approx(1.0, abs=1e-6)


def test_mismatched_inputs_are_refused():
    with pytest.raises(ValueError, match="2 expert inputs, 1 learner inputs"):
        logit_gradient_penalty(lambda a, b: a, [torch.zeros(2, 1)] * 2, [torch.zeros(2, 1)])
