"""A Gaussian policy squashed onto the action range."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from tensordict.nn import InteractionType, NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal

from torchrl_il import keys
from torchrl_il.policies.networks import make_mlp

__all__ = ["make_gaussian_policy"]


def make_gaussian_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    scale_lb: float = 1e-4,
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> ProbabilisticActor:
    """A diagonal Gaussian over the MLP's output, squashed by tanh onto the action bounds.

    The log-likelihood is exact (it includes the tanh's log-determinant). Acting
    deterministically returns ``tanh(loc)`` rescaled to the bounds: the image of the
    Gaussian's mode. Labels exactly on the bounds have no finite likelihood under a
    tanh; the BC loss shrinks them inside first (see
    :class:`~torchrl_il.objectives.BehaviorCloningLoss`).

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths.
        activation: hidden activation.
        scale_lb: lower bound on the Gaussian's scale.
        observation_key: the entry read.
        action_key: the entry written.

    Returns:
        A ``ProbabilisticActor`` writing ``"loc"``, ``"scale"`` and ``action_key``.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_gaussian_policy(Unbounded(shape=(5,)), Bounded(-1, 1, shape=(1,)))
        >>> from tensordict import TensorDict
        >>> policy(TensorDict({"observation": torch.zeros(2, 5)}, [2]))["action"].shape
        torch.Size([2, 1])
    """
    act_dim = action_spec.shape[-1]
    net = nn.Sequential(
        make_mlp(observation_spec.shape[-1], 2 * act_dim, num_cells=num_cells, activation=activation),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=scale_lb),
    )
    module = TensorDictModule(net, in_keys=[observation_key], out_keys=[keys.LOC, keys.SCALE])
    return ProbabilisticActor(
        module,
        in_keys=[keys.LOC, keys.SCALE],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={
            "low": action_spec.space.low.clone(),
            "high": action_spec.space.high.clone(),
            "safe_tanh": False,
        },
        default_interaction_type=InteractionType.DETERMINISTIC,
        return_log_prob=False,
    )
