"""``algo=airl``: adversarial inverse reinforcement learning (Fu et al., 2018) on a SAC learner.

The discriminator is built from a reward term ``g(s)`` and a potential ``h(s)``:

``f(s, a, s') = g(s) + gamma * h(s') - h(s)``,
``D(s, a, s') = exp(f) / (exp(f) + pi(a | s))``,

with ``pi`` the learner's current policy, so that its log-odds is ``f - log pi(a | s)``.
It is trained as GAIL's is (expert transitions against replay ones, a binary
cross-entropy, here on the logits, with the gradient penalty on ``f``), and SAC's reward
is the log-odds ``log D - log(1 - D) = f - log pi(a | s)``, clipped. ``g`` depends on the
state alone, the form whose reward is disentangled from the dynamics; ``h`` shapes it by
a potential, which leaves the optimal policy unchanged. The expert's actions are scored
a little inside the action bounds, where a squashed Gaussian's density is finite.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torch.nn import functional as F

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.off_policy import AdversarialSAC, adversarial_options, run_off_policy
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.envs import action_bounds
from torchrl_il.objectives import shrink_into_bounds
from torchrl_il.policies.networks import fit_input_normalizers, make_mlp
from torchrl_il.trainers import SACSettings

__all__ = ["AIRLDiscriminator", "AIRLTrainer", "run_airl"]

#: the discriminator batches' flat entries beside "observation" and "action"
NEXT_OBSERVATION = "next_observation"
LOG_PROB = "policy_log_prob"
#: how far inside the action bounds the expert's actions are scored (a fraction of the half-range)
ACTION_MARGIN = 1e-3


class AIRLDiscriminator(nn.Module):
    """``f(s, s') = g(s) + gamma * (1 - terminated) * h(s') - h(s)``: AIRL's shaped reward.

    Args:
        obs_dim: the observation's size.
        gamma: the discount of the shaping term (the learner's).
        num_cells: hidden widths of ``g`` and ``h``.

    Example:
        >>> import torch
        >>> d = AIRLDiscriminator(3, gamma=0.9, num_cells=(8,))
        >>> s, s_next = torch.randn(4, 3), torch.randn(4, 3)
        >>> torch.allclose(d.f(s, s_next), d.g(s) + 0.9 * d.h(s_next) - d.h(s))
        True
    """

    def __init__(self, obs_dim: int, *, gamma: float, num_cells=(256, 256)) -> None:
        super().__init__()
        self.gamma = gamma
        self.g = make_mlp(obs_dim, 1, num_cells=num_cells, activation="relu")
        self.h = make_mlp(obs_dim, 1, num_cells=num_cells, activation="relu")

    def f(self, observation: torch.Tensor, next_observation: torch.Tensor,
          terminated: torch.Tensor | None = None) -> torch.Tensor:
        """``[n, 1]``: the reward term plus the shaping ``gamma * h(s') - h(s)``."""
        next_h = self.h(next_observation)
        if terminated is not None:
            next_h = next_h * (~terminated.bool()).to(next_h.dtype)
        return self.g(observation) + self.gamma * next_h - self.h(observation)

    def logits(self, observation, next_observation, log_prob, terminated=None) -> torch.Tensor:
        """``log D - log(1 - D) = f - log pi(a | s)``; ``log_prob`` is ``[n, 1]``."""
        return self.f(observation, next_observation, terminated) - log_prob


class AIRLTrainer(AdversarialSAC):
    """SAC on AIRL's reward ``f - log pi``, the discriminator trained alongside.

    Args:
        task, settings, run_dir, logger, seed, evaluate, actor: as for
            :class:`~torchrl_il.trainers.SoftActorCritic`.
        demonstrations: the expert's transitions, with ``"observation"``,
            ``"expert_action"`` and ``("next", "observation")``.
        disc_num_cells: hidden widths of ``g`` and ``h``.
        disc_lr, disc_every, grad_penalty, reward_clip: as for
            :class:`~torchrl_il.algorithms.off_policy.AdversarialSAC` (the penalty is on
            ``f``, at mixtures of expert and learner ``(s, s')``).
    """

    def __init__(self, task: str, settings: SACSettings, run_dir: str | Path, logger, *,
                 demonstrations: TensorDictBase, disc_num_cells=(256, 256), **kwargs) -> None:
        if (keys.NEXT, keys.OBSERVATION) not in demonstrations.keys(True):
            raise ValueError("algo=airl needs the demonstrations' next observations (\"next\", \"observation\")")
        super().__init__(task, settings, run_dir, logger, demonstrations=demonstrations, **kwargs)
        self.expert_next_obs = demonstrations.get((keys.NEXT, keys.OBSERVATION)).float()
        self.low, self.high = action_bounds(self.action_spec)
        self.discriminator = AIRLDiscriminator(self.obs_dim, gamma=settings.gamma, num_cells=disc_num_cells)
        fit_input_normalizers(self.discriminator.g, self.expert_obs)
        fit_input_normalizers(self.discriminator.h, self.expert_obs)
        self.disc_module = self.discriminator

    def log_prob(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[n, 1]``: ``log pi(a | s)`` under the current policy, ``a`` moved just inside the bounds."""
        action = shrink_into_bounds(action, self.low, self.high, ACTION_MARGIN)
        with torch.no_grad():
            dist = self.actor.get_dist(TensorDict({keys.OBSERVATION: observation}, observation.shape[:-1]))
            return dist.log_prob(action).unsqueeze(-1)

    def expert_batch(self, n: int) -> TensorDict:
        idx = torch.randint(self.expert_obs.shape[0], (n,))
        obs, act = self.expert_obs[idx], self.expert_act[idx]
        return TensorDict({keys.OBSERVATION: obs, keys.ACTION: act, NEXT_OBSERVATION: self.expert_next_obs[idx],
                           keys.TERMINATED: torch.zeros(n, 1, dtype=torch.bool),
                           LOG_PROB: self.log_prob(obs, act)}, [n])

    def learner_batch(self, sample: TensorDictBase) -> TensorDict:
        obs, act = sample.get(keys.OBSERVATION), sample.get(keys.ACTION)
        return TensorDict({keys.OBSERVATION: obs, keys.ACTION: act,
                           NEXT_OBSERVATION: sample.get((keys.NEXT, keys.OBSERVATION)),
                           keys.TERMINATED: sample.get((keys.NEXT, keys.TERMINATED)),
                           LOG_PROB: self.log_prob(obs, act)}, sample.batch_size)

    def discriminator_logits(self, batch: TensorDictBase) -> torch.Tensor:
        return self.discriminator.logits(batch.get(keys.OBSERVATION), batch.get(NEXT_OBSERVATION),
                                         batch.get(LOG_PROB), batch.get(keys.TERMINATED))

    def penalty_inputs(self):
        return (keys.OBSERVATION, NEXT_OBSERVATION), self.discriminator.f

    def discriminator_loss(self, expert: TensorDict, learner: TensorDict) -> tuple[torch.Tensor, dict]:
        expert_logits, learner_logits = self.discriminator_logits(expert), self.discriminator_logits(learner)
        loss = (F.binary_cross_entropy_with_logits(expert_logits, torch.ones_like(expert_logits))
                + F.binary_cross_entropy_with_logits(learner_logits, torch.zeros_like(learner_logits)))
        return loss, {}


def run_airl(ctx: RunContext) -> AlgorithmResult:
    """Demonstrations, then SAC on AIRL's reward; resumes a run found in its directory."""
    return run_off_policy(ctx, AIRLTrainer, adversarial_options(ctx.cfg.algo), settings=("grad_penalty",))
