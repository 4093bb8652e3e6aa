"""The settings of a SAC run, apart from the agent: a config schema loads them without TorchRL."""

from __future__ import annotations

import dataclasses
import math

__all__ = ["SACSettings"]


@dataclasses.dataclass
class SACSettings:
    """The knobs of a SAC run; also the Hydra schema of ``scripts/train_expert.py``'s ``sac`` node.

    Steps count agent steps summed over the ``num_envs`` batched environments (with an
    action repeat, each is ``repeat`` control steps of the task). Evaluations during
    training run on ``eval_episodes`` episodes from task seed ``eval_seed``, away from the
    seeds 0-9 of a final evaluation. Out-of-range values are refused when the settings
    are built.
    """

    total_steps: int = 300_000
    init_random_steps: int = 5_000
    num_envs: int = 4
    frames_per_batch: int = 128
    updates_per_frame: float = 1.0
    batch_size: int = 256
    buffer_size: int = 1_000_000
    num_cells: list[int] = dataclasses.field(default_factory=lambda: [256, 256])
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 0.1
    eval_every: int = 10_000
    eval_episodes: int = 5
    eval_seed: int = 1000
    checkpoint_every: int = 25_000
    progress: bool = True
    #: the whole update as one compiled graph (:class:`~torchrl_il.trainers.sac_step.CompiledSACStep`,
    #: equal to the eager update, eager where it cannot compile); ``False``: TorchRL's ``SACLoss`` and
    #: ``torch.optim.Adam``, eagerly
    compile: bool = True

    def __post_init__(self) -> None:
        for name in ("updates_per_frame", "lr", "gamma", "tau", "alpha_init"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"sac.{name} must be a finite number, got {getattr(self, name)}")
        positive = ("total_steps", "num_envs", "frames_per_batch", "batch_size", "buffer_size",
                    "eval_episodes")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"sac.{name} must be at least 1, got {getattr(self, name)}")
        if self.init_random_steps < 0:
            raise ValueError(f"sac.init_random_steps must be at least 0, got {self.init_random_steps}")
        if self.updates_per_frame <= 0:
            raise ValueError(f"sac.updates_per_frame must be positive, got {self.updates_per_frame}")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(
                f"sac.frames_per_batch ({self.frames_per_batch}) must be a multiple of "
                f"sac.num_envs ({self.num_envs})"
            )
        if not 0.0 < self.gamma <= 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"sac.gamma and sac.tau must be in (0, 1], got {self.gamma}, {self.tau}")
