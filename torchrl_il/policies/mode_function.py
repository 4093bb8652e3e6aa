"""Acting without the TensorDict round trip, for the policies this library builds.

A collector step is a few hundred microseconds of work; a ``TensorDictModule`` call
adds tens of microseconds of its own (``TensorDict.from_any`` alone looks for pandas
on ``sys.path`` for every output, about 90 us here). For the two policy heads of
:mod:`torchrl_il.policies`, the deterministic action is a plain function of the
observation tensor, so the expert/learner mixture calls that function instead.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_il.policies.gaussian import tanh_normal_parts

__all__ = ["deterministic_action_fn"]


def deterministic_action_fn(
    policy: TensorDictModuleBase,
) -> tuple[NestedKey, Callable[[torch.Tensor], torch.Tensor]] | None:
    """``(input key, observation -> action)`` computing the policy's mode, or ``None``.

    Covers a one-entry deterministic ``TensorDictModule`` and the tanh-Normal actor
    of :func:`~torchrl_il.policies.make_gaussian_policy` (its mode is
    ``center + half_width * tanh(loc)``); any other policy returns ``None`` and
    goes through its TensorDict interface.
    """
    if type(policy) is TensorDictModule and len(policy.in_keys) == 1 and len(policy.out_keys) == 1:
        return policy.in_keys[0], policy.module
    head = tanh_normal_parts(policy)
    if head is None:
        return None
    net, in_key, low, high = head
    center, half_width = (high + low) / 2, (high - low) / 2

    def mode(observation: torch.Tensor) -> torch.Tensor:
        loc = net(observation)[0]
        return center + half_width * loc.tanh()

    return in_key, mode
