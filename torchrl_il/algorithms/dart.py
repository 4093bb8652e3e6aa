"""``algo=dart``: Disturbances for Augmenting Robot Trajectories (Laskey et al., 2017).

The expert drives with Gaussian noise on its executed action, and its clean action
is the label, so the demonstrations show it recovering from the kind of mistakes
the learner will make. The noise covariance is either fixed or, as in the paper,
refitted after each round to the learner's error on the expert's data,
``Sigma_{k+1} = gain * E[(pi_k(s) - pi*(s))^2]`` (diagonal).
"""

from __future__ import annotations

import torch
from tensordict.nn import InteractionType, set_interaction_type

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import InteractiveRun, RoundCollector, RoundData, run_interactive
from torchrl_il.data.sources import DEMONSTRATION

__all__ = ["DARTCollector", "run_dart"]


class DARTCollector(RoundCollector):
    """The noisy expert drives; the stored ``"expert_action"`` is its clean action.

    Args:
        noise_std: the first round's standard deviation per action dimension, in
            action units.
        fit: ``"learner_error"`` refits the noise after every round; ``"fixed"`` keeps it.
        gain: scales the fitted variance.
    """

    def __init__(self, noise_std: torch.Tensor, *, fit: str = "learner_error", gain: float = 1.0) -> None:
        if fit not in ("learner_error", "fixed"):
            raise ValueError(f"noise fit must be 'learner_error' or 'fixed', got {fit!r}")
        self.noise_std = noise_std.float()
        self.fit = fit
        self.gain = gain

    def collect(self, run: InteractiveRun, round_index: int) -> RoundData:
        policy = run.mixture(round_index, beta=1.0, expert_noise=self.noise_std)
        data = run.rollouts(policy, round_index)
        data.set(keys.SOURCE, torch.full((data.shape[0],), DEMONSTRATION, dtype=torch.long))
        steps = data.shape[0]
        return RoundData(data, expert_queries=steps, env_steps=steps, episodes=run.episodes_per_round,
                         info={"noise_std": self.noise_std.mean().item()})

    @torch.no_grad()
    def after_training(self, run: InteractiveRun, round_index: int, data: RoundData) -> None:
        if self.fit == "fixed":
            return
        states = data.transitions.select(keys.OBSERVATION).clone()
        with set_interaction_type(InteractionType.DETERMINISTIC):
            predicted = run.policy(states).get(keys.ACTION)
        error = predicted - data.transitions.get(keys.EXPERT_ACTION)
        self.noise_std = (self.gain * error.pow(2).mean(0)).sqrt()

    def state_dict(self) -> dict:
        return {"noise_std": self.noise_std}

    def load_state_dict(self, state: dict) -> None:
        self.noise_std = state["noise_std"]


def run_dart(ctx: RunContext) -> dict:
    """DART over ``algo.rounds`` rounds."""
    algo = ctx.cfg.algo
    spec = ctx.env.action_spec
    half_range = (spec.space.high - spec.space.low).reshape(-1)[-spec.shape[-1]:].float() / 2
    return run_interactive(ctx, DARTCollector(algo.noise_std * half_range, fit=algo.noise_fit,
                                              gain=algo.noise_gain))
