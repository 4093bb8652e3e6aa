"""Gates of expert-gated DAgger: when the expert takes the wheel from the learner.

HG-DAgger (Kelly et al., 2019) lets the learner drive and hands control to the
expert while a gate says the learner is going wrong; only those takeover segments
are labelled. EnsembleDAgger (Menda et al., 2019) gates the same way and labels every
visited state, as DAgger does. Three gates:

* :class:`ExpertGate`, the expert's own judgement: the learner's action is further
  from the expert's than a threshold. The expert watches (is queried) every step.
* :class:`EnsembleGate`, the learner's uncertainty alone: the spread of an ensemble
  of learner heads exceeds a threshold. The expert is needed only once it fires.
* :class:`EnsembleDAggerGate`, EnsembleDAgger's rule (Menda et al., 2019): the spread
  or the learner's discrepancy from the expert exceeds its threshold.

A gate maps a TensorDict that holds ``"learner_action"`` (and ``"expert_action"``
or the ensemble spread) to a boolean ``[..., 1]`` "take over now".
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_il import keys

__all__ = ["ACTION_SPREAD", "ENSEMBLE_GATES", "EnsembleDAggerGate", "EnsembleGate", "ExpertGate", "Gate", "GATES"]

#: Written by an ensemble policy: the spread of its members' actions, ``[..., 1]``,
#: as a fraction of the action range (max over action dimensions of the std).
ACTION_SPREAD = keys.ACTION_SPREAD


class Gate:
    """``gate(tensordict, low, high) -> bool [..., 1]``: whether the expert takes over.

    Attributes:
        needs_expert: whether the expert must be queried on every step to decide.
    """

    needs_expert: bool = True

    def __call__(self, tensordict: TensorDictBase, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


class ExpertGate(Gate):
    """Fires where ``max_i |a_i - a*_i| / (high_i - low_i) > threshold``.

    Args:
        threshold: the tolerated deviation, a fraction of the action range.
    """

    needs_expert = True

    def __init__(self, threshold: float = 0.1) -> None:
        self.threshold = threshold

    def __call__(self, tensordict, low, high):
        gap = (tensordict.get(keys.LEARNER_ACTION) - tensordict.get(keys.EXPERT_ACTION)).abs()
        return ((gap / (high - low)).amax(-1, keepdim=True)) > self.threshold


class EnsembleGate(Gate):
    """Fires where the ensemble's spread (``"action_spread"``) exceeds ``threshold``.

    Args:
        threshold: the tolerated spread, a fraction of the action range.
    """

    needs_expert = False

    def __init__(self, threshold: float = 0.05) -> None:
        self.threshold = threshold

    def __call__(self, tensordict, low, high):
        spread = tensordict.get(ACTION_SPREAD, None)
        if spread is None:
            raise KeyError(
                f"the ensemble gate needs {ACTION_SPREAD!r} from the learner; "
                "use an ensemble policy (algo.ensemble_size > 1)"
            )
        return spread > self.threshold


class EnsembleDAggerGate(Gate):
    """EnsembleDAgger's rule (Menda et al., 2019): the learner acts only while it is both sure and right.

    Fires where the ensemble's spread exceeds ``spread_threshold`` (the learner's
    doubt) or the learner's action is more than ``threshold`` from the expert's
    (max over action dimensions, as a fraction of the action range): the expert
    watches every step.

    Args:
        threshold: the tolerated discrepancy from the expert, a fraction of the action range.
        spread_threshold: the tolerated spread, a fraction of the action range.
    """

    needs_expert = True

    def __init__(self, threshold: float = 0.1, spread_threshold: float = 0.05) -> None:
        self.discrepancy = ExpertGate(threshold)
        self.spread = EnsembleGate(spread_threshold)

    def __call__(self, tensordict, low, high):
        return self.spread(tensordict, low, high) | self.discrepancy(tensordict, low, high)


GATES = {"expert": ExpertGate, "ensemble": EnsembleGate, "ensemble_dagger": EnsembleDAggerGate}
#: The gates that read an ensemble's spread: their learner is an ensemble.
ENSEMBLE_GATES = ("ensemble", "ensemble_dagger")
