"""A Gaussian policy squashed onto the action range."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict.nn import (
    InteractionType,
    NormalParamExtractor,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
)
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal

from torchrl_il import keys
from torchrl_il.envs.registry import action_bounds
from torchrl_il.policies.networks import make_mlp

__all__ = ["make_gaussian_policy", "tanh_normal_parts"]


def make_gaussian_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    scale_lb: float = 0.3,
    chunk: int = 1,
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
        scale_lb: lower bound on the Gaussian's scale, in the tanh's pre-image. The
            default 0.3 keeps the likelihood from concentrating on the many
            near-stationary labels of a demonstration at the expense of the rare moving
            ones (the head rows of ``docs/defaults.md``).
        chunk: the actions predicted at once; above 1 the MLP outputs ``2 * chunk *
            action_dim`` values and the actor writes ``[*B, chunk, action_dim]`` (an
            action chunk, which :class:`~torchrl_il.policies.ActionChunkPolicy` executes).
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
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1, got {chunk}")
    act_dim = action_spec.shape[-1]
    low, high = action_spec.space.low.clone(), action_spec.space.high.clone()
    layers = [make_mlp(observation_spec.shape[-1], 2 * chunk * act_dim, num_cells=num_cells, activation=activation)]
    if chunk > 1:
        # [*B, 2 k d] -> [*B, k, 2 d]: each step of the chunk its own (loc, scale).
        layers.append(nn.Unflatten(-1, (chunk, 2 * act_dim)))
        low, high = action_bounds(action_spec)
        action_spec = Bounded(low.expand(chunk, act_dim).clone(), high.expand(chunk, act_dim).clone(),
                              shape=(chunk, act_dim), dtype=action_spec.dtype)
    net = nn.Sequential(
        *layers,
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
            "low": low,
            "high": high,
            "safe_tanh": False,
        },
        default_interaction_type=InteractionType.DETERMINISTIC,
        return_log_prob=False,
    )


def tanh_normal_parts(
    actor: TensorDictModuleBase,
) -> tuple[nn.Module, NestedKey, torch.Tensor, torch.Tensor] | None:
    """The parameter network, its input key and the bounds of a tanh-Normal actor.

    Returns ``None`` unless ``actor`` is a plain ``params -> TanhNormal`` sequence whose
    parameter network reads one entry and writes the distribution's ``loc`` and
    ``scale``: only then does :func:`torchrl_il.objectives.bc.tanh_normal_log_prob` compute exactly what the
    actor's own distribution would.
    """
    if not isinstance(actor, ProbabilisticTensorDictSequential) or len(actor.module) != 2:
        return None
    params, head = actor.module
    if type(params) is not TensorDictModule or not isinstance(head, ProbabilisticTensorDictModule):
        return None
    kwargs = dict(head.distribution_kwargs)
    low = kwargs.pop("low", -1.0)
    high = kwargs.pop("high", 1.0)
    kwargs.pop("safe_tanh", None)
    kwargs.pop("upscale", None)  # only read when tanh_loc is set
    if (
        head.distribution_class is not TanhNormal
        or kwargs.pop("tanh_loc", False)
        or kwargs.pop("event_dims", 1) != 1
        or kwargs
        or list(head.dist_keys) != ["loc", "scale"]
        or list(head.in_keys) != list(params.out_keys)
        or len(params.in_keys) != 1
    ):
        return None
    return (
        params.module,
        params.in_keys[0],
        torch.as_tensor(low, dtype=torch.float32).clone(),
        torch.as_tensor(high, dtype=torch.float32).clone(),
    )
