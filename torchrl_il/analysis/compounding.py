"""The compounding-error analysis: expected mistakes against the horizon.

With the cost ``c(s, a) = 1`` where the learner's action differs from the expert's
(:func:`torchrl_il.evaluation.disagreement`, the same function evaluation uses) and a
learner that errs with probability at most ``eps`` on its training distribution,
the expected total cost over ``T`` steps is ``O(eps * T)`` when that distribution is
the learner's own (DAgger) and ``O(eps * T^2)`` in the worst case when it is not
(behavioral cloning): after a first mistake the learner is where it never trained
(Ross and Bagnell, 2010; Ross, Gordon and Bagnell, 2011).

Given per-step costs ``cost[episode, t]`` along a learner's own rollouts, this module
computes the mean cumulative cost ``J(T)``, fits the exponent of ``J(T) ~ T^k`` on
log-log axes with a bootstrap confidence interval (resampling whole episodes), and
the survival curve ``P(no mistake before t)`` that the bound is built on, and the
mistake rate on the learner's own states (:func:`on_policy_eps`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = [
    "ExponentFit",
    "bc_worst_case_cost",
    "cumulative_cost",
    "cumulative_cost_band",
    "fit_exponent",
    "fit_range",
    "fit_up_to_one_over_eps",
    "horizon_grid",
    "on_policy_eps",
    "survival_curve",
]


def cumulative_cost(cost: torch.Tensor) -> torch.Tensor:
    """``J(T)`` for ``T = 1 .. len``: the mean over episodes of the cost summed to ``T``.

    Args:
        cost: ``[episodes, T]`` per-step costs (0/1 mistakes).
    """
    return cost.double().cumsum(-1).mean(0)


def cumulative_cost_band(
    cost: torch.Tensor, horizons: torch.Tensor, *, bootstrap: int = 1000, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``J(T)`` at ``horizons`` with its bootstrap 95% band (episodes resampled).

    Returns:
        ``(mean, low, high)``, each ``[len(horizons)]``.
    """
    totals = cost.double().cumsum(-1)[:, horizons.long() - 1]
    n = totals.shape[0]
    draws = torch.randint(n, (bootstrap, n), generator=generator)
    means = torch.stack([totals[rows].mean(0) for rows in draws])
    return totals.mean(0), means.quantile(0.025, dim=0), means.quantile(0.975, dim=0)


def survival_curve(cost: torch.Tensor) -> torch.Tensor:
    """``P(no mistake in steps 0 .. t-1)`` for ``t = 0 .. T-1``, over episodes."""
    mistakes_before = torch.cumsum(cost.double(), -1) - cost.double()
    return (mistakes_before == 0).double().mean(0)


def horizon_grid(low: int, high: int, points: int = 20) -> torch.Tensor:
    """About ``points`` integer horizons spaced evenly in log between ``low`` and ``high``."""
    grid = torch.logspace(math.log10(low), math.log10(high), points, dtype=torch.float64)
    return torch.unique(grid.round().long())


def _slope(horizons: torch.Tensor, values: torch.Tensor) -> float:
    x, y = horizons.double().log(), values.double().log()
    x = x - x.mean()
    return float((x * (y - y.mean())).sum() / (x * x).sum())


@dataclass
class ExponentFit:
    """The fitted ``k`` of ``J(T) ~ T^k`` and its bootstrap 95% interval.

    ``estimable`` is False where some horizon has zero mean cost (no mistake was
    seen), so the log-log fit does not exist ("not estimable"), or where the range
    of horizons a fit would need is too short; ``reason`` then says why ("not
    measurable (reason)").
    """

    exponent: float
    low: float
    high: float
    estimable: bool = True
    reason: str = ""

    @classmethod
    def not_estimable(cls, reason: str = "") -> ExponentFit:
        return cls(math.nan, math.nan, math.nan, estimable=False, reason=reason)

    def __str__(self) -> str:
        if not self.estimable:
            return f"not measurable ({self.reason})" if self.reason else "not estimable"
        return f"{self.exponent:.2f} [{self.low:.2f}, {self.high:.2f}]"


def fit_exponent(
    cost: torch.Tensor,
    horizons: torch.Tensor,
    *,
    bootstrap: int = 1000,
    generator: torch.Generator | None = None,
) -> ExponentFit:
    """Least-squares slope of ``log J(T)`` on ``log T``, bootstrapped by episode.

    Args:
        cost: ``[episodes, T_max]`` per-step costs.
        horizons: the ``T`` values to fit over (each at most ``T_max``).
        bootstrap: resamples of the episodes, with replacement.
        generator: random numbers for the resampling.

    Example:
        >>> cost = (torch.rand(2000, 100, generator=torch.Generator().manual_seed(0)) < 0.01).float()
        >>> fit = fit_exponent(cost, horizon_grid(10, 100), bootstrap=200)
        >>> 0.9 < fit.exponent < 1.1
        True
    """
    index = horizons.long() - 1
    totals = cost.double().cumsum(-1)[:, index]  # [episodes, horizons]
    mean = totals.mean(0)
    if bool((mean <= 0).any()):
        return ExponentFit.not_estimable()
    exponent = _slope(horizons, mean)
    n = totals.shape[0]
    draws = torch.randint(n, (bootstrap, n), generator=generator)
    slopes = []
    for rows in draws:
        resampled = totals[rows].mean(0)
        if bool((resampled > 0).all()):
            slopes.append(_slope(horizons, resampled))
    if not slopes:
        return ExponentFit(exponent, math.nan, math.nan)
    s = torch.tensor(slopes, dtype=torch.float64)
    return ExponentFit(exponent, float(s.quantile(0.025)), float(s.quantile(0.975)))


#: The shortest 1/eps over which :func:`fit_up_to_one_over_eps` fits an exponent by default: four horizons.
MIN_FIT_HORIZON = 4


def fit_range(eps: float, horizon: int, *, min_reach: int = MIN_FIT_HORIZON) -> tuple[int, int] | None:
    """The horizons ``(first, last)`` of a fit up to about ``1 / eps``; ``None`` where that is too short.

    ``last`` is ``1 / eps`` rounded (at most ``horizon``; the whole episode when
    ``eps`` is 0) and ``first`` is ``min(10, last // 4)`` (at least 1), so the range
    spans a factor of four at least.

    Example:
        >>> fit_range(0.02, 1000), fit_range(0.002, 200), fit_range(0.4, 1000, min_reach=20)
        ((10, 50), (10, 200), None)
    """
    last = min(horizon, round(1 / eps)) if eps > 0 else horizon
    if last < min_reach:
        return None
    return max(1, min(10, last // 4)), last


def fit_up_to_one_over_eps(cost: torch.Tensor, eps: float, *, min_reach: int = MIN_FIT_HORIZON,
                           bootstrap: int = 1000,
                           generator: torch.Generator | None = None) -> tuple[int, ExponentFit]:
    """The exponent of ``J(T) ~ T^k`` where the theory speaks: over ``T`` up to about ``1 / eps``.

    Past ``1 / eps`` steps every learner has made its mistake and ``J(T)`` grows linearly,
    BC's and DAgger's alike, so a fit that runs far beyond it tends to 1 whatever happened
    before. The horizons are those of :func:`fit_range`.

    Args:
        cost: ``[episodes, T_max]`` per-step costs.
        eps: the mistake rate whose ``1 / eps`` ends the range.
        min_reach: the shortest ``1 / eps``, in steps, that is fitted.
        bootstrap: resamples of the episodes, with replacement.
        generator: random numbers for the resampling.

    Returns:
        ``(1 / eps in steps, the fit)``; not measurable, with the reason, when
        ``1 / eps`` is under ``min_reach`` steps.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> first = (torch.rand(1000, 1000, generator=g) < 0.01).float()  # a first mistake at rate 0.01 ...
        >>> cost = (first.cumsum(-1) > 0).float()  # ... and a mistake at every step after it: eps T^2 / 2 early
        >>> reach, fit = fit_up_to_one_over_eps(cost, 0.01, bootstrap=50)
        >>> whole = fit_exponent(cost, horizon_grid(10, 1000), bootstrap=50)  # the whole episode: towards 1
        >>> reach, round(fit.exponent, 1), round(whole.exponent, 1)
        (100, 1.8, 1.6)
        >>> print(fit_up_to_one_over_eps(cost, 0.4, min_reach=20)[1])
        not measurable (1/eps = 2 steps, under 20)
    """
    horizon = cost.shape[1]
    span = fit_range(eps, horizon, min_reach=min_reach)
    reach = min(horizon, round(1 / eps)) if eps > 0 else horizon
    if span is None:
        return reach, ExponentFit.not_estimable(f"1/eps = {reach} step{'' if reach == 1 else 's'}, under {min_reach}")
    return reach, fit_exponent(cost, horizon_grid(*span), bootstrap=bootstrap, generator=generator)


def on_policy_eps(cost: torch.Tensor, alive: torch.Tensor | None = None, *, from_step: int = 0) -> float:
    """The mistake rate on the learner's own states: its mistakes over the steps it took.

    ``cost`` is along the learner's own rollouts, so this is ``eps`` measured on the
    state distribution it induces, where the held-out ``eps`` is measured on the
    expert's. With ``from_step``, only steps ``t >= from_step`` count: over the last
    part of the episode it is the rate at which ``J(T)`` grows at large ``T``.

    Args:
        cost: ``[episodes, T]`` per-step costs (0/1 mistakes).
        alive: ``[episodes, T]``, true on the steps an episode took (all of them by default).
        from_step: the first step counted.

    Raises:
        ValueError: no step is counted.

    Example:
        >>> cost = torch.tensor([[1., 0., 0., 1.], [0., 0., 1., 1.]])
        >>> on_policy_eps(cost), on_policy_eps(cost, from_step=2)
        (0.5, 0.75)
        >>> on_policy_eps(cost, torch.tensor([[True] * 4, [True, True, False, False]]))
        0.3333333333333333
    """
    alive = torch.ones_like(cost, dtype=torch.bool) if alive is None else alive.bool()
    if alive.shape != cost.shape:
        raise ValueError(f"alive has shape {tuple(alive.shape)}, the cost {tuple(cost.shape)}")
    steps = alive[:, from_step:]
    counted = int(steps.sum())
    if counted == 0:
        raise ValueError(f"no step from step {from_step} of {cost.shape[1]} to measure eps on")
    return float((cost.double()[:, from_step:] * steps).sum() / counted)


def bc_worst_case_cost(eps: float, q: float, horizon: int) -> torch.Tensor:
    """The closed form ``J(T) = sum_{t=1..T} [(1-eps)^(t-1) eps + (1 - (1-eps)^(t-1)) q]``.

    The expected cost of a learner that errs with probability ``eps`` while on the
    expert's states and ``q`` once a mistake has taken it off them for good.
    """
    t = torch.arange(1, horizon + 1, dtype=torch.float64)
    on_path = (1 - eps) ** (t - 1)
    return torch.cumsum(on_path * eps + (1 - on_path) * q, 0)
