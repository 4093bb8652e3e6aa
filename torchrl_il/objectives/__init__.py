"""Loss modules: what each policy family is trained to minimize."""

from torchrl_il.objectives.bc import BehaviorCloningLoss, shrink_into_bounds
from torchrl_il.objectives.ensemble import EnsembleBCLoss
from torchrl_il.objectives.heads import HEAD_LOSSES, HeadLoss, MaximumLikelihoodLoss, make_loss

__all__ = [
    "HEAD_LOSSES",
    "BehaviorCloningLoss",
    "EnsembleBCLoss",
    "HeadLoss",
    "MaximumLikelihoodLoss",
    "make_loss",
    "shrink_into_bounds",
]

# Importing a head's loss module registers it for make_loss.
from torchrl_il.objectives.autoregressive import AutoregressiveLoss  # noqa: E402
from torchrl_il.objectives.mog import MoGLoss  # noqa: E402
from torchrl_il.objectives.realnvp import RealNVPLoss  # noqa: E402

__all__ += ["AutoregressiveLoss", "MoGLoss", "RealNVPLoss"]

from torchrl_il.objectives.cvae import CVAELoss
from torchrl_il.objectives.stein import svgd_direction
from torchrl_il.objectives.svgd import SVGDLoss

__all__ += ["CVAELoss", "SVGDLoss", "svgd_direction"]
