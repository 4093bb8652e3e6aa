"""Loss modules: what each policy family is trained to minimize, and the learner a run trains."""

from torchrl_il.objectives.act import ACTLoss
from torchrl_il.objectives.adversarial import logit_gradient_penalty
from torchrl_il.objectives.autoregressive import AutoregressiveLoss
from torchrl_il.objectives.backbone import BackboneLoss
from torchrl_il.objectives.bc import BehaviorCloningLoss, shrink_into_bounds
from torchrl_il.objectives.chunking import ActionChunkLoss, chunk_targets
from torchrl_il.objectives.cvae import CVAELoss
from torchrl_il.objectives.diffusion import DiffusionLoss
from torchrl_il.objectives.ensemble import EnsembleBCLoss
from torchrl_il.objectives.heads import HeadLoss, MaximumLikelihoodLoss
from torchrl_il.objectives.learner import HEAD_LOSSES, LOSS_OPTIONS, build_learner, loss_options, make_loss
from torchrl_il.objectives.mog import MoGLoss
from torchrl_il.objectives.realnvp import RealNVPLoss
from torchrl_il.objectives.stein import svgd_direction
from torchrl_il.objectives.svgd import SVGDLoss

__all__ = [
    "HEAD_LOSSES",
    "LOSS_OPTIONS",
    "ACTLoss",
    "ActionChunkLoss",
    "AutoregressiveLoss",
    "BackboneLoss",
    "BehaviorCloningLoss",
    "CVAELoss",
    "DiffusionLoss",
    "EnsembleBCLoss",
    "HeadLoss",
    "MaximumLikelihoodLoss",
    "MoGLoss",
    "RealNVPLoss",
    "SVGDLoss",
    "build_learner",
    "chunk_targets",
    "loss_options",
    "logit_gradient_penalty",
    "make_loss",
    "shrink_into_bounds",
    "svgd_direction",
]
