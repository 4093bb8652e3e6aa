"""SAC for the algorithms: :class:`torchrl_il.trainers.SoftActorCritic` with the run's settings schema.

``SACTrainer`` is the name the run-folder tests and scripts import the trainer by; it is
:class:`~torchrl_il.trainers.SoftActorCritic` itself, not TorchRL's
``torchrl.trainers.algorithms.SACTrainer``.
"""

from torchrl_il.config.schemas import SACSettings
from torchrl_il.trainers.sac import CHECKPOINT_FILE, SoftActorCritic

SACTrainer = SoftActorCritic

__all__ = ["CHECKPOINT_FILE", "SACSettings", "SACTrainer", "SoftActorCritic"]
