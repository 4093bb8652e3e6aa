"""Beta schedules: the probability that the expert acts in DAgger round ``i``.

A schedule is a tiny callable object, ``schedule(i) -> beta``, as in the
``imitation`` library's ``BetaSchedule``. Ross et al. (2011) require only that the
average beta over rounds goes to zero; ``first_round`` (the expert in round 0, the
learner after) is the variant most often used in practice. In a run's config a
schedule is the node ``algo.beta_schedule``, whose ``_target_`` names one of the
classes here (``algo/beta_schedule=exponential algo.beta_schedule.p=0.7``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = [
    "BETA_SCHEDULES",
    "BetaSchedule",
    "ConstantBeta",
    "ExponentialBeta",
    "FirstRoundBeta",
    "LinearBeta",
    "make_beta_schedule",
]


class BetaSchedule:
    """``schedule(round_index) -> beta`` in [0, 1].

    Example:
        >>> [LinearBeta(beta0=1.0, rounds_to_zero=4)(i) for i in range(3)]
        [1.0, 0.75, 0.5]
    """

    def __call__(self, round_index: int) -> float:
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantBeta(BetaSchedule):
    """The same beta every round."""

    beta: float = 1.0

    def __call__(self, round_index: int) -> float:
        return self.beta


@dataclass(frozen=True)
class LinearBeta(BetaSchedule):
    """``beta0`` in round 0, falling linearly to 0 at ``rounds_to_zero`` and staying there."""

    beta0: float = 1.0
    rounds_to_zero: int = 5

    def __call__(self, round_index: int) -> float:
        if self.rounds_to_zero <= 0:
            return 0.0
        return self.beta0 * max(0.0, 1.0 - round_index / self.rounds_to_zero)


@dataclass(frozen=True)
class ExponentialBeta(BetaSchedule):
    """``beta_i = p ** i``."""

    p: float = 0.5

    def __call__(self, round_index: int) -> float:
        return self.p**round_index


@dataclass(frozen=True)
class FirstRoundBeta(BetaSchedule):
    """The expert alone in round 0 (plain demonstrations), the learner alone after."""

    def __call__(self, round_index: int) -> float:
        return 1.0 if round_index == 0 else 0.0


BETA_SCHEDULES = ("constant", "linear", "exponential", "first_round")


def make_beta_schedule(
    kind: Literal["constant", "linear", "exponential", "first_round"],
    *,
    beta0: float = 1.0,
    p: float = 0.5,
    rounds_to_zero: int = 5,
) -> BetaSchedule:
    """Builds a schedule by name.

    Example:
        >>> [make_beta_schedule("exponential", p=0.5)(i) for i in range(3)]
        [1.0, 0.5, 0.25]
    """
    if kind == "constant":
        return ConstantBeta(beta0)
    if kind == "linear":
        return LinearBeta(beta0, rounds_to_zero)
    if kind == "exponential":
        return ExponentialBeta(p)
    if kind == "first_round":
        return FirstRoundBeta()
    raise ValueError(f"unknown beta schedule {kind!r}; valid schedules: {', '.join(BETA_SCHEDULES)}")
