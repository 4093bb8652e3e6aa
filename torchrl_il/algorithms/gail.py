"""``algo=gail``: adversarial imitation with an off-policy learner (Discriminator-Actor-Critic).

A discriminator ``D(s, a)`` learns to tell the expert's demonstrations from the learner's
replay data with TorchRL's ``GAILLoss`` (binary cross-entropy on the probability ``D``)
plus the project's gradient penalty on its logits
(:func:`~torchrl_il.objectives.logit_gradient_penalty`: ``GAILLoss``'s own penalty is on
the probability, which the sigmoid flattens where the logits, the reward, are steepest).
The learner is SAC (:class:`~torchrl_il.algorithms.off_policy.AdversarialSAC`) whose
reward, computed afresh for every sampled batch, is the discriminator's log-odds
``log D(s, a) - log(1 - D(s, a))``: positive where a transition looks like the expert's
(Ho and Ermon, 2016; Kostrikov et al., 2019). The environment's own reward is never used
for learning; it is only logged. ``expert_labels`` stays at the demonstrations' size
while ``env_steps`` (the learner's own steps) grows.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import GAILLoss

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.off_policy import AdversarialSAC, adversarial_options, run_off_policy
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.policies.networks import fit_input_normalizers, make_mlp
from torchrl_il.trainers import SACSettings

__all__ = ["Discriminator", "GAILTrainer", "run_gail"]

#: where GAILLoss reads the learner's (collector's) transitions
COLLECTOR_OBSERVATION = "collector_observation"
COLLECTOR_ACTION = "collector_action"
#: Where the discriminator writes D(s, a), a probability: GAILLoss reads it under this key,
#: although TorchRL names it "d_logits".
DISCRIMINATOR_PROBABILITY = "d_logits"


class Discriminator(nn.Module):
    """``D(s, a)``: an MLP on the concatenated observation and action, and a sigmoid.

    :meth:`logits` is the pre-sigmoid output, the log-odds that is the learner's reward;
    ``forward`` returns the probability, as ``GAILLoss`` (a binary cross-entropy) wants.
    The input normalizer is fitted on the expert's transitions.
    """

    def __init__(self, obs_dim: int, action_dim: int, num_cells=(256, 256)) -> None:
        super().__init__()
        self.net = make_mlp(obs_dim + action_dim, 1, num_cells=num_cells, activation="relu")

    def logits(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], dim=-1))

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(observation, action))


class GAILTrainer(AdversarialSAC):
    """SAC on the discriminator's log-odds, with the discriminator trained alongside.

    Args:
        task, settings, run_dir, logger, seed, evaluate, actor: as for
            :class:`~torchrl_il.trainers.SoftActorCritic`.
        demonstrations: the expert's transitions, with ``"observation"`` and
            ``"expert_action"``.
        disc_num_cells: hidden widths of the discriminator.
        disc_lr, disc_every, grad_penalty, reward_clip: as for
            :class:`~torchrl_il.algorithms.off_policy.AdversarialSAC` (the penalty is on
            the logits, at mixtures of expert and learner ``(s, a)``).
    """

    def __init__(self, task: str, settings: SACSettings, run_dir: str | Path, logger, *,
                 demonstrations: TensorDictBase, disc_num_cells=(256, 256), **kwargs) -> None:
        super().__init__(task, settings, run_dir, logger, demonstrations=demonstrations, **kwargs)
        self.discriminator = Discriminator(self.obs_dim, self.expert_act.shape[-1], disc_num_cells)
        fit_input_normalizers(self.discriminator, torch.cat([self.expert_obs, self.expert_act], -1))
        module = TensorDictModule(self.discriminator, in_keys=[keys.OBSERVATION, keys.ACTION],
                                  out_keys=[DISCRIMINATOR_PROBABILITY])
        # The penalty is the project's, on the logits (discriminator_step): none inside GAILLoss.
        self.disc_loss = GAILLoss(module, use_grad_penalty=False)
        self.disc_loss.set_keys(expert_observation=keys.OBSERVATION, expert_action=keys.ACTION,
                                collector_observation=COLLECTOR_OBSERVATION, collector_action=COLLECTOR_ACTION,
                                discriminator_pred=DISCRIMINATOR_PROBABILITY)
        self.disc_module = self.disc_loss

    def _disc_params(self):
        # GAILLoss keeps the discriminator's parameters functionally; load them in the module.
        return self.disc_loss.discriminator_network_params.to_module(self.disc_loss.discriminator_network)

    def expert_batch(self, n: int) -> TensorDict:
        idx = torch.randint(self.expert_obs.shape[0], (n,))
        return TensorDict({keys.OBSERVATION: self.expert_obs[idx], keys.ACTION: self.expert_act[idx]}, [n])

    def learner_batch(self, sample: TensorDictBase) -> TensorDict:
        return sample.select(keys.OBSERVATION, keys.ACTION)

    def discriminator_logits(self, batch: TensorDictBase) -> torch.Tensor:
        with self._disc_params():
            return self.discriminator.logits(batch.get(keys.OBSERVATION), batch.get(keys.ACTION))

    def penalty_inputs(self):
        def logits(observation, action):
            with self._disc_params():
                return self.discriminator.logits(observation, action)

        return (keys.OBSERVATION, keys.ACTION), logits

    def discriminator_loss(self, expert: TensorDict, learner: TensorDict) -> tuple[torch.Tensor, dict]:
        batch = expert.clone(False)
        batch.set(COLLECTOR_OBSERVATION, learner.get(keys.OBSERVATION))
        batch.set(COLLECTOR_ACTION, learner.get(keys.ACTION))
        return self.disc_loss(batch)["loss"], {}

    def reward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The learner's reward: the discriminator's log-odds, clipped; ``[..., 1]``."""
        return self.reward_of(TensorDict({keys.OBSERVATION: observation, keys.ACTION: action},
                                         observation.shape[:-1]))


def run_gail(ctx: RunContext) -> AlgorithmResult:
    """Demonstrations, then SAC on the discriminator's reward; resumes a run found in its directory."""
    return run_off_policy(ctx, GAILTrainer, adversarial_options(ctx.cfg.algo), settings=("grad_penalty",))
