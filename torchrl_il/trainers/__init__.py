"""Trainers: the loops that own an optimizer and turn a loss and data into a trained policy.

:class:`BCTrainer` takes gradient steps on a replay buffer the caller owns
(:func:`make_replay_buffer`); :class:`SoftActorCritic` learns from its own collector with
TorchRL's SAC pieces and ``torchrl.trainers`` hooks. Both write the checkpoints of
:mod:`torchrl_il.trainers.checkpoint`; the compiled step and the closed forms they rely
on are the fast paths of :mod:`torchrl_il.trainers.fast_paths`, and SAC's whole update as one
compiled graph is :class:`CompiledSACStep` (:mod:`torchrl_il.trainers.sac_step`).
"""

from torchrl_il.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "bc": ("BCTrainer", "LR_SCHEDULES", "LossData", "make_replay_buffer", "resolve_lr_schedule"),
    "checkpoint": ("load_checkpoint", "save_checkpoint"),
    "device": ("DEVICES", "on_host", "resolve_device"),
    "fast_paths": ("CompiledAdamStep", "matmul_precision"),
    "sac": ("SoftActorCritic", "make_sac_actor", "make_sac_qvalue"),
    "sac_step": ("CompiledSACStep",),
    "settings": ("SACSettings",),
})
