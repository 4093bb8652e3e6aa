"""Trainers: the loops that own an optimizer and turn a loss and data into a trained policy.

:class:`BCTrainer` takes gradient steps on a replay buffer the caller owns
(:func:`make_replay_buffer`); :class:`SoftActorCritic` learns from its own collector with
TorchRL's SAC pieces and ``torchrl.trainers`` hooks. Both write the checkpoints of
:mod:`torchrl_il.trainers.checkpoint`; the compiled step and the closed forms they rely
on are the fast paths of :mod:`torchrl_il.trainers.fast_paths`.
"""

from torchrl_il.trainers.bc import BCTrainer, LossData, make_replay_buffer
from torchrl_il.trainers.checkpoint import load_checkpoint, save_checkpoint
from torchrl_il.trainers.fast_paths import CompiledAdamStep, matmul_precision
from torchrl_il.trainers.sac import SACSettings, SoftActorCritic, make_sac_actor, make_sac_qvalue

__all__ = [
    "BCTrainer",
    "CompiledAdamStep",
    "LossData",
    "SACSettings",
    "SoftActorCritic",
    "load_checkpoint",
    "make_replay_buffer",
    "make_sac_actor",
    "make_sac_qvalue",
    "matmul_precision",
    "save_checkpoint",
]
