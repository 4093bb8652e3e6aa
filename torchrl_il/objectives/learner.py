"""The loss of any policy, and the one builder of a run's learner (its policy and its loss).

:func:`make_loss` is the one place that pairs a policy with its loss module, from
the table :data:`HEAD_LOSSES` of the multimodal heads; :func:`build_learner` builds
a run's policy from its ``policy``, ``backbone`` and ``env`` nodes and its loss from
the ``loss`` node, for BC, every interactive algorithm, the ensembles, GAIL's
pre-training and the analyses alike.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec
from torchrl.objectives import LossModule

from torchrl_il.objectives.act import ACTLoss
from torchrl_il.objectives.autoregressive import AutoregressiveLoss
from torchrl_il.objectives.backbone import BackboneLoss
from torchrl_il.objectives.bc import BehaviorCloningLoss
from torchrl_il.objectives.chunking import ActionChunkLoss
from torchrl_il.objectives.cvae import CVAELoss
from torchrl_il.objectives.diffusion import DiffusionLoss
from torchrl_il.objectives.ensemble import EnsembleBCLoss
from torchrl_il.objectives.heads import HeadLoss
from torchrl_il.objectives.mog import MoGLoss
from torchrl_il.objectives.realnvp import RealNVPLoss
from torchrl_il.objectives.svgd import SVGDLoss
from torchrl_il.policies import ActionChunkPolicy, EnsemblePolicy
from torchrl_il.policies.backbones import BackbonePolicy, policy_from_config
from torchrl_il.policies.multimodal import (
    ACTPolicy,
    AutoregressivePolicy,
    CVAEPolicy,
    DiffusionPolicy,
    MixtureOfGaussiansPolicy,
    MultimodalPolicy,
    RealNVPPolicy,
    SVGDPolicy,
)

__all__ = ["HEAD_LOSSES", "LOSS_OPTIONS", "build_learner", "ensemble_size_of", "loss_options", "make_loss"]

#: multimodal policy class -> the loss module class that trains it (a subclass of a
#: listed class is trained by the listed class's loss).
HEAD_LOSSES: dict[type[MultimodalPolicy], type[HeadLoss]] = {
    MixtureOfGaussiansPolicy: MoGLoss,
    CVAEPolicy: CVAELoss,
    RealNVPPolicy: RealNVPLoss,
    SVGDPolicy: SVGDLoss,
    AutoregressivePolicy: AutoregressiveLoss,
    DiffusionPolicy: DiffusionLoss,
    ACTPolicy: ACTLoss,
}

#: The options every policy's loss takes (the ``loss`` config node's common fields).
LOSS_OPTIONS = ("label_margin", "action_dropout")


def _head_loss_class(policy: MultimodalPolicy) -> type[HeadLoss]:
    for cls in type(policy).__mro__:
        if cls in HEAD_LOSSES:
            return HEAD_LOSSES[cls]
    raise ValueError(
        f"no loss for {type(policy).__name__}; heads with a loss: {', '.join(c.__name__ for c in HEAD_LOSSES)}"
    )


def _head_options(loss_class: type, options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` checked against what ``loss_class`` takes beyond the common options."""
    takes = [name for name, p in inspect.signature(loss_class).parameters.items()
             if p.kind is inspect.Parameter.KEYWORD_ONLY and name not in LOSS_OPTIONS]
    unknown = [key for key in options if key not in takes]
    if unknown:
        raise ValueError(f"unknown option {unknown[0]!r} of {loss_class.__name__}; valid options: "
                         + (", ".join(takes) or "none"))
    return dict(options)


def make_loss(policy: TensorDictModuleBase, *, label_margin: float = 1e-3, action_dropout: float = 0.0,
              **head_options: Any) -> LossModule:
    """The loss that trains ``policy``: its head's loss module, or BC's likelihood / regression.

    A multimodal head gets its loss from :data:`HEAD_LOSSES`, with ``head_options``
    (a CVAE's ``kl_weight``, SVGD's ``bandwidth``, the autoregressive head's
    ``label_smoothing``); an :class:`~torchrl_il.policies.EnsemblePolicy` gets one
    loss per member; an :class:`~torchrl_il.policies.ActionChunkPolicy` gets its head's
    loss on chunks of labels (:class:`~torchrl_il.objectives.ActionChunkLoss`); a
    :class:`~torchrl_il.policies.backbones.BackbonePolicy` gets its
    head's loss on the backbone's features (with ``action_dropout``, see
    :class:`~torchrl_il.objectives.backbone.BackboneLoss`).

    Args:
        policy: the policy to train.

    Keyword Args:
        label_margin: fraction of the half-range that labels are moved inside the bounds.
        action_dropout: for a backbone that reads the previous action, the fraction of
            training examples where it is zeroed.
        **head_options: options of a multimodal head's loss.

    Raises:
        ValueError: an option the policy's loss does not take, or ``action_dropout``
            without a backbone, in one line naming the valid options.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies import make_policy
        >>> policy = make_policy("gaussian", Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,)))
        >>> type(make_loss(policy)).__name__
        'BehaviorCloningLoss'
        >>> cvae = make_policy("cvae", Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,)), num_cells=(16,))
        >>> make_loss(cvae, kl_weight=0.5).kl_weight
        0.5
    """
    if isinstance(policy, BackbonePolicy):
        head_loss = make_loss(policy.head, label_margin=label_margin, **head_options)
        return BackboneLoss(policy, head_loss, action_dropout=action_dropout)
    if action_dropout:
        raise ValueError("action_dropout needs a backbone that reads the previous action")
    if isinstance(policy, EnsemblePolicy):
        members = [make_loss(m, label_margin=label_margin, **head_options) for m in policy.members]
        return EnsembleBCLoss(policy, members)
    if isinstance(policy, ActionChunkPolicy):
        return ActionChunkLoss(policy, make_loss(policy.head, label_margin=label_margin, **head_options))
    if isinstance(policy, MultimodalPolicy):
        loss_class = _head_loss_class(policy)
        return loss_class(policy, label_margin=label_margin, **_head_options(loss_class, head_options))
    _head_options(BehaviorCloningLoss, head_options)
    return BehaviorCloningLoss(policy, label_margin=label_margin)


def loss_options(cfg: DictConfig) -> dict[str, Any]:
    """The ``loss`` node of a run's config as keyword arguments of :func:`make_loss`."""
    node = OmegaConf.select(cfg, "loss")
    return OmegaConf.to_container(node, resolve=True) if node is not None else {}


def ensemble_size_of(cfg: DictConfig) -> int:
    """The learner's members a run's config asks for: ``algo.ensemble_size`` under a gate that reads the
    spread (``ensemble``, ``ensemble_dagger``), else 1."""
    if OmegaConf.select(cfg, "algo.gate") in ("ensemble", "ensemble_dagger"):
        return int(OmegaConf.select(cfg, "algo.ensemble_size"))
    return 1


def build_learner(cfg: DictConfig, observation_spec: TensorSpec, action_spec: TensorSpec, *,
                  ensemble_size: int | None = None) -> tuple[TensorDictModuleBase, LossModule]:
    """A run's learner: the policy its config names and the loss that trains it.

    The policy is the ``policy`` head behind the ``backbone`` (see
    :func:`~torchrl_il.policies.backbones.policy_from_config`); with
    ``ensemble_size > 1``, an :class:`~torchrl_il.policies.EnsemblePolicy` of that
    many such policies, initialized one after the other. The loss takes the ``loss``
    node's options.

    Args:
        cfg: the run's config (its ``policy``, ``backbone``, ``env`` and ``loss`` nodes).
        observation_spec: the task's observation spec.
        action_spec: the task's action spec.

    Keyword Args:
        ensemble_size: members of an ensemble; 1 builds the policy alone; ``None`` reads
            it from the config (:func:`ensemble_size_of`).

    Returns:
        ``(policy, loss)``.

    Example:
        >>> from omegaconf import OmegaConf
        >>> from torchrl.data import Bounded, Unbounded
        >>> cfg = OmegaConf.create({"env": {"name": "reacher_easy"}, "backbone": {"name": "mlp", "angles": "sincos"},
        ...                         "policy": {"_target_": "torchrl_il.policies.make_gaussian_policy",
        ...                                    "name": "gaussian", "num_cells": [16]},
        ...                         "loss": {"label_margin": 1e-3, "action_dropout": 0.0}})
        >>> policy, loss = build_learner(cfg, Unbounded(shape=(6,)), Bounded(-1, 1, shape=(2,)), ensemble_size=2)
        >>> [type(m).__name__ for m in policy.members], type(loss).__name__
        (['BackbonePolicy', 'BackbonePolicy'], 'EnsembleBCLoss')
    """
    if ensemble_size is None:
        ensemble_size = ensemble_size_of(cfg)
    if ensemble_size > 1:
        members = [policy_from_config(cfg, observation_spec, action_spec) for _ in range(ensemble_size)]
        policy: TensorDictModuleBase = EnsemblePolicy(members, action_spec=action_spec)
    else:
        policy = policy_from_config(cfg, observation_spec, action_spec)
    return policy, make_loss(policy, **loss_options(cfg))
