"""The policy registry: one entry per Hydra ``policy`` choice."""

from __future__ import annotations

from collections.abc import Callable

from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_il.policies.deterministic import make_deterministic_policy
from torchrl_il.policies.gaussian import make_gaussian_policy
from torchrl_il.policies.multimodal import (
    make_autoregressive_policy,
    CVAEPolicy,
    make_diffusion_policy,
    make_mog_policy,
    make_realnvp_policy,
    SVGDPolicy,
)

__all__ = ["POLICIES", "make_policy"]

#: name -> factory(observation_spec, action_spec, **options)
POLICIES: dict[str, Callable[..., TensorDictModuleBase]] = {
    "gaussian": make_gaussian_policy,
    "deterministic": make_deterministic_policy,
    "mog": make_mog_policy,
    "cvae": CVAEPolicy,
    "realnvp": make_realnvp_policy,
    "svgd": SVGDPolicy,
    "autoregressive": make_autoregressive_policy,
    "diffusion": make_diffusion_policy,
}


def make_policy(
    name: str, observation_spec: TensorSpec, action_spec: TensorSpec, **options
) -> TensorDictModuleBase:
    """Builds a registered policy by name.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> env = make_env("cartpole_swingup")
        >>> policy = make_policy("gaussian", env.observation_spec["observation"], env.action_spec)
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; valid policies: {', '.join(POLICIES)}")
    return POLICIES[name](observation_spec, action_spec, **options)
