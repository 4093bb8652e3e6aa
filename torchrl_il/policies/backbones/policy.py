"""A backbone in front of any policy head, and the one builder of a run's policy."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import TensorSpec, Unbounded

from torchrl_il.envs.registry import angle_dims, velocity_dims
from torchrl_il.instantiate import instantiate
from torchrl_il.policies.backbones.inputs import LearnerInputs
from torchrl_il.policies.backbones.recurrent import RecurrentBackbone
from torchrl_il.policies.backbones.window import FEATURES, WindowBackbone
from torchrl_il.policies.chunking import CHUNK_OPTIONS, make_chunked_policy
from torchrl_il.policies.networks import fit_input_normalizers

__all__ = ["ANGLES", "BACKBONES", "OBSERVATIONS", "BackbonePolicy", "build_policy", "make_backbone", "policy_from_config"]

#: The Hydra ``backbone`` choices.
BACKBONES = ("mlp", "history", "lstm", "gru")
#: What the learner may see of the observation.
OBSERVATIONS = ("full", "no_velocity")
#: How the learner sees the task's raw hinge angles (``TaskSpec.angle_dims``).
ANGLES = ("raw", "sincos")


class BackbonePolicy(TensorDictSequential):
    """``backbone -> "features" -> head``: a history window or a recurrent cell, then any head.

    Args:
        backbone: a :class:`WindowBackbone` or a :class:`RecurrentBackbone`.
        head: any policy head of the ``policy`` group, built to read ``"features"``.
    """

    def __init__(self, backbone: TensorDictModuleBase, head: TensorDictModuleBase) -> None:
        super().__init__(backbone, head)
        self.backbone = backbone
        self.head = head

    @property
    def recurrent(self) -> bool:
        return self.backbone.recurrent

    def make_primer(self) -> list:
        """The transforms that add what the policy reads and remembers to an environment."""
        primers = list(self.backbone.make_primer())
        head_primer = getattr(self.head, "make_primer", lambda: None)()
        if head_primer is not None:
            primers.extend(head_primer if isinstance(head_primer, (list, tuple)) else [head_primer])
        return primers

    def fit_normalizers(self, data: TensorDictBase) -> None:
        """Fits input statistics on prepared training data (see ``prepare`` of the backbone)."""
        if self.recurrent:
            self.backbone.fit_normalizer(data)
        else:
            fit_input_normalizers(self.head, data.get(FEATURES))


def _observation_dims(observation: str, task: str | None, obs_dim: int) -> list[int] | None:
    if observation not in OBSERVATIONS:
        raise ValueError(f"unknown backbone.observation {observation!r}; valid choices: {', '.join(OBSERVATIONS)}")
    if observation == "full":
        return None
    if task is None:
        raise ValueError("backbone.observation=no_velocity needs the task, to know which dims are velocities")
    hidden = set(velocity_dims(task))
    if not hidden:
        raise ValueError(f"task {task!r} has no velocity entry to hide")
    return [d for d in range(obs_dim) if d not in hidden]


def _sincos_dims(angles: str, task: str | None) -> list[int]:
    if angles not in ANGLES:
        raise ValueError(f"unknown backbone.angles {angles!r}; valid choices: {', '.join(ANGLES)}")
    if angles == "raw":
        return []
    if task is None:
        raise ValueError("backbone.angles=sincos needs the task, to know which dims are angles")
    return angle_dims(task)  # empty (nothing to encode) where the task has none


def make_backbone(
    name: str,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    task: str | None = None,
    observation: str = "full",
    previous_action: bool = False,
    angles: str = "raw",
    length: int = 1,
    hidden_size: int = 128,
    num_layers: int = 1,
    sequence_length: int = 32,
    slice_from: str = "random",
) -> TensorDictModuleBase | None:
    """The backbone a ``backbone`` choice names; ``None`` for a plain ``mlp`` on the observation."""
    if name not in BACKBONES:
        raise ValueError(f"unknown backbone {name!r}; valid backbones: {', '.join(BACKBONES)}")
    obs_dim, act_dim = int(observation_spec.shape[-1]), int(action_spec.shape[-1])
    inputs = LearnerInputs(obs_dim, act_dim, observation_dims=_observation_dims(observation, task, obs_dim),
                           previous_action=previous_action, sincos_dims=_sincos_dims(angles, task))
    if name == "mlp":
        return None if inputs.is_identity else WindowBackbone(inputs, length=1)
    if name == "history":
        return WindowBackbone(inputs, length=length)
    return RecurrentBackbone(inputs, cell=name, hidden_size=hidden_size, num_layers=num_layers,
                             sequence_length=sequence_length, slice_from=slice_from)


def build_policy(
    head: Mapping[str, Any] | Any,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    backbone: Mapping[str, Any] | None = None,
    task: str | None = None,
) -> TensorDictModuleBase:
    """The policy of a run: the ``policy`` head, behind the ``backbone`` where there is one.

    Args:
        head: the ``policy`` config node (with ``_target_``).
        observation_spec: the task's observation spec.
        action_spec: the task's action spec.

    Keyword Args:
        backbone: the ``backbone`` config node; ``None``, or ``mlp`` on the full
            observation, builds the head alone.
        task: the task name (to find its velocity dims).

    The head node's ``chunk``, ``execute`` and ``temporal_ensemble`` (where set) are
    not its factory's: with ``chunk > 1`` the head predicts action chunks and an
    :class:`~torchrl_il.policies.ActionChunkPolicy` executes them
    (:func:`~torchrl_il.policies.make_chunked_policy`).

    Example:
        >>> from omegaconf import OmegaConf
        >>> from torchrl_il.envs import make_env
        >>> env = make_env("cartpole_swingup")
        >>> head = OmegaConf.create({"_target_": "torchrl_il.policies.make_gaussian_policy", "name": "gaussian"})
        >>> policy = build_policy(head, env.observation_spec["observation"], env.action_spec,
        ...                       backbone={"name": "history", "length": 4})
        >>> type(policy).__name__, policy.backbone.feature_dim
        ('BackbonePolicy', 20)
    """
    if not isinstance(head, DictConfig):
        head = OmegaConf.create(dict(head))
    # The chunking options configure the wrapper around the head, not the head's factory.
    chunking = {key: head[key] for key in CHUNK_OPTIONS if head.get(key) is not None}
    if any(key in head for key in CHUNK_OPTIONS):
        head = OmegaConf.create({key: value for key, value in OmegaConf.to_container(head, resolve=True).items()
                                 if key not in CHUNK_OPTIONS})

    def factory(observation_spec: TensorSpec, action_spec: TensorSpec, **options: Any) -> TensorDictModuleBase:
        return instantiate(head, observation_spec=observation_spec, action_spec=action_spec, **options)

    options = dict(backbone or {"name": "mlp"})
    name = options.pop("name", "mlp")
    module = make_backbone(name, observation_spec, action_spec, task=task, **options)
    if module is None:
        return make_chunked_policy(factory, observation_spec, action_spec, name=head.get("name"), **chunking)
    feature_spec = Unbounded(shape=(module.feature_dim,))
    head_module = make_chunked_policy(factory, feature_spec, action_spec, name=head.get("name"),
                                      observation_key=FEATURES, **chunking)
    return BackbonePolicy(module, head_module)


def policy_from_config(cfg, observation_spec: TensorSpec, action_spec: TensorSpec) -> TensorDictModuleBase:
    """:func:`build_policy` from a run's config (its ``policy``, ``backbone`` and ``env`` nodes).

    A config without a ``backbone`` node builds the plain head.
    """
    backbone = OmegaConf.select(cfg, "backbone")
    backbone = OmegaConf.to_container(backbone, resolve=True) if backbone is not None else None
    return build_policy(cfg.policy, observation_spec, action_spec, backbone=backbone, task=cfg.env.name)
