"""``algo=dart``: Disturbances for Augmenting Robot Trajectories (Laskey et al., 2017).

The expert drives with Gaussian noise on its executed action, and its clean action
is the label, so the demonstrations show it recovering from the kind of mistakes
the learner will make (:class:`~torchrl_il.collectors.NoisyExpertRollouts`). The
noise covariance is either fixed or, as in the paper, refitted after each round to
the learner's error on held-out episodes of the noisy expert,
``Sigma_{k+1} = gain * E[(pi_k(s) - pi*(s))^2]`` (diagonal).
"""

from __future__ import annotations

from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import run_interactive
from torchrl_il.collectors import NoisyExpertRollouts

__all__ = ["run_dart"]


def run_dart(ctx: RunContext) -> dict:
    """DART over ``algo.rounds`` rounds; ``algo.noise_std`` is a fraction of the half action range."""
    algo = ctx.cfg.algo
    spec = ctx.env.action_spec
    half_range = (spec.space.high - spec.space.low).reshape(-1)[-spec.shape[-1]:].float() / 2
    return run_interactive(ctx, NoisyExpertRollouts(algo.noise_std * half_range, fit=algo.noise_fit,
                                                    gain=algo.noise_gain, held_out=algo.held_out_episodes))
