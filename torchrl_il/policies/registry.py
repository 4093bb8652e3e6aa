"""The policy registry: one entry per Hydra ``policy`` choice."""

from __future__ import annotations

from collections.abc import Callable

from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_il.policies.chunking import make_chunked_policy
from torchrl_il.policies.deterministic import make_deterministic_policy
from torchrl_il.policies.gaussian import make_gaussian_policy
from torchrl_il.policies.multimodal import (
    make_act_policy,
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
    "act": make_act_policy,
}


def make_policy(
    name: str,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    chunk: int = 1,
    execute: int | None = None,
    temporal_ensemble: float | None = None,
    **options,
) -> TensorDictModuleBase:
    """Builds a registered policy by name.

    Args:
        name: the head, a key of :data:`POLICIES`.
        observation_spec: what it reads.
        action_spec: the task's action spec.

    Keyword Args:
        chunk: actions predicted at once; above 1 the head is wrapped in an
            :class:`~torchrl_il.policies.ActionChunkPolicy` (``gaussian``,
            ``deterministic``, ``diffusion`` and ``act`` only).
        execute: receding horizon: actions executed before planning again (``None``: ``chunk``).
        temporal_ensemble: ACT's temporal ensembling rate (``None``: receding horizon).
        **options: the head's own options.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> env = make_env("cartpole_swingup")
        >>> policy = make_policy("gaussian", env.observation_spec["observation"], env.action_spec)
        >>> chunked = make_policy("deterministic", env.observation_spec["observation"], env.action_spec, chunk=4)
        >>> type(chunked).__name__, chunked.execute
        ('ActionChunkPolicy', 4)
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; valid policies: {', '.join(POLICIES)}")
    return make_chunked_policy(POLICIES[name], observation_spec, action_spec, chunk=chunk, execute=execute,
                               temporal_ensemble=temporal_ensemble, name=name, **options)
