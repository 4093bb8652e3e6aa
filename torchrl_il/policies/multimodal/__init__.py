"""Policy heads that can represent several modes of the expert's actions."""

from torchrl_il.policies.multimodal.act import ACTNetwork, ACTPolicy, make_act_policy
from torchrl_il.policies.multimodal.autoregressive import AutoregressivePolicy, make_autoregressive_policy
from torchrl_il.policies.multimodal.base import LATENT, POLICY_STATE, MultimodalPolicy
from torchrl_il.policies.multimodal.cvae import CVAEPolicy, LatentGaussianDecoder
from torchrl_il.policies.multimodal.diffusion import DiffusionPolicy, NoisePredictionNetwork, make_diffusion_policy
from torchrl_il.policies.multimodal.mog import MixtureOfGaussiansPolicy, make_mog_policy
from torchrl_il.policies.multimodal.realnvp import RealNVPPolicy, make_realnvp_policy
from torchrl_il.policies.multimodal.svgd import SVGDPolicy

__all__ = [
    "ACTNetwork",
    "ACTPolicy",
    "LATENT",
    "POLICY_STATE",
    "AutoregressivePolicy",
    "CVAEPolicy",
    "DiffusionPolicy",
    "LatentGaussianDecoder",
    "MixtureOfGaussiansPolicy",
    "MultimodalPolicy",
    "NoisePredictionNetwork",
    "RealNVPPolicy",
    "SVGDPolicy",
    "make_act_policy",
    "make_autoregressive_policy",
    "make_diffusion_policy",
    "make_mog_policy",
    "make_realnvp_policy",
]
