"""The compounding-error estimators, validated on the chain MDP where the theory is exact and on synthetic costs."""

import math

import pytest
import torch

from torchrl_il.analysis import (
    bc_worst_case_cost,
    cumulative_cost,
    cumulative_cost_band,
    fit_exponent,
    fit_range,
    fit_up_to_one_over_eps,
    horizon_grid,
    on_policy_eps,
    simulate_chain,
    survival_curve,
)

EPS, Q = 0.002, 0.5
HORIZON = int(1 / EPS)  # horizons from 10 to 1/eps
ROLLOUTS = 10_000


@pytest.fixture(scope="module")
def chain_costs():
    g = torch.Generator().manual_seed(0)
    bc = simulate_chain("bc", eps=EPS, q=Q, horizon=HORIZON, rollouts=ROLLOUTS, generator=g)
    dagger = simulate_chain("dagger", eps=EPS, q=Q, horizon=HORIZON, rollouts=ROLLOUTS, generator=g)
    return bc, dagger


def test_bc_cost_matches_the_closed_form_within_its_band(chain_costs):
    bc, _ = chain_costs
    horizons = horizon_grid(10, HORIZON)
    mean, low, high = cumulative_cost_band(bc, horizons, bootstrap=300, generator=torch.Generator().manual_seed(1))
    exact = bc_worst_case_cost(EPS, Q, HORIZON)[horizons - 1]
    inside = (low <= exact) & (exact <= high)
    # 95% bands at ~20 horizons: allow one miss, as a 95% band may.
    assert int(inside.sum()) >= len(horizons) - 1, (exact, low, high)


def test_fitted_exponents_are_two_for_bc_and_one_for_dagger(chain_costs):
    bc, dagger = chain_costs
    horizons = horizon_grid(10, HORIZON)
    g = torch.Generator().manual_seed(2)
    bc_fit = fit_exponent(bc, horizons, bootstrap=300, generator=g)
    dagger_fit = fit_exponent(dagger, horizons, bootstrap=300, generator=g)
    assert 1.7 <= bc_fit.exponent <= 2.3 and bc_fit.low <= bc_fit.exponent <= bc_fit.high
    assert 0.8 <= dagger_fit.exponent <= 1.2 and dagger_fit.low <= dagger_fit.exponent <= dagger_fit.high
    assert bc_fit.low > dagger_fit.high


def test_dagger_cost_is_eps_times_t(chain_costs):
    _, dagger = chain_costs
    J = cumulative_cost(dagger)
    assert J[HORIZON - 1].item() == pytest.approx(EPS * HORIZON, rel=0.05)


def test_survival_is_one_minus_eps_to_the_t(chain_costs):
    bc, _ = chain_costs
    s = survival_curve(bc)
    t = torch.arange(HORIZON, dtype=torch.float64)
    assert s[0].item() == 1.0
    assert torch.allclose(s, (1 - EPS) ** t, atol=0.01)


def test_no_mistakes_is_not_estimable():
    fit = fit_exponent(torch.zeros(50, 100), horizon_grid(10, 100))
    assert not fit.estimable and str(fit) == "not estimable" and math.isnan(fit.exponent)


def _quadratic_then_linear(eps, *, episodes=500, horizon=1000, seed=0):
    """0/1 costs with ``E J(T) = eps T^2 / 2`` up to ``T = 1/eps`` and a mistake at every step after it."""
    t = torch.arange(horizon, dtype=torch.float64)
    rate = (eps * (2 * t + 1) / 2).clamp(max=1.0)
    return (torch.rand(episodes, horizon, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
            < rate).float()


@pytest.mark.parametrize("eps, horizon, expected", [
    (1 / 52, 1000, (10, 52)),  # cartpole's 1/eps
    (1 / 74, 1000, (10, 74)),  # pendulum's
    (0.05, 1000, (5, 20)),  # a short range starts below 10: a factor of four at least
    (0.002, 200, (10, 200)),  # at most the episode
    (0.0, 300, (10, 300)),  # no mistake: the whole episode
])
def test_fit_range_ends_at_one_over_eps(eps, horizon, expected):
    assert fit_range(eps, horizon, min_reach=20) == expected


def test_fit_ends_at_one_over_eps():
    # Costs of 1 beyond step 60 only: a fit that ends at 1/eps = 50 sees none of them.
    cost = (torch.rand(400, 200, generator=torch.Generator().manual_seed(0)) < 0.02).float()
    cost[:, 60:] = 1.0
    reach, fit = fit_up_to_one_over_eps(cost, 0.02, min_reach=20, bootstrap=50)
    _, same = fit_up_to_one_over_eps(cost[:, :50], 0.02, min_reach=20, bootstrap=50)
    assert reach == 50 and fit.exponent == pytest.approx(same.exponent, abs=1e-12)


def test_eps_t_squared_gives_two_up_to_one_over_eps_and_towards_one_beyond():
    eps = 0.01
    exact = torch.arange(1000, dtype=torch.float64).mul(2).add(1).mul(eps).expand(3, 1000)  # J(T) = eps T^2
    reach, fit = fit_up_to_one_over_eps(exact, eps, min_reach=20, bootstrap=20)
    assert reach == 100 and fit.exponent == pytest.approx(2.0, abs=1e-9)
    cost = _quadratic_then_linear(eps)
    g = torch.Generator().manual_seed(1)
    reach, fit = fit_up_to_one_over_eps(cost, eps, min_reach=20, bootstrap=200, generator=g)
    whole = fit_exponent(cost, horizon_grid(10, 1000), bootstrap=200, generator=g)
    assert reach == 100 and 1.85 <= fit.exponent <= 2.15 and fit.low <= 2.0 <= fit.high, fit
    assert whole.exponent < 1.75 and whole.high < fit.low, (whole, fit)  # pulled towards 1 by the linear part


def test_short_one_over_eps_is_not_measurable_with_its_reason():
    cost = _quadratic_then_linear(0.4, episodes=20, horizon=100)
    reach, fit = fit_up_to_one_over_eps(cost, 0.4, min_reach=20)
    assert reach == 2 and not fit.estimable and math.isnan(fit.exponent)
    assert fit.reason == "1/eps = 2 steps, under 20" and str(fit) == "not measurable (1/eps = 2 steps, under 20)"
    assert fit_range(0.4, 100, min_reach=20) is None
    assert fit_up_to_one_over_eps(cost, 0.05, min_reach=20)[1].estimable  # 1/eps = 20: measured


def test_on_policy_eps_is_the_mistakes_over_the_steps_taken():
    cost = torch.tensor([[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0]])
    assert on_policy_eps(cost) == 3 / 8
    assert on_policy_eps(cost, from_step=2) == 1 / 4
    # An episode that ended after two steps counts two steps (its cost after the end is 0).
    alive = torch.tensor([[True] * 4, [True, True, False, False]])
    assert on_policy_eps(cost, alive) == 3 / 6
    assert on_policy_eps(cost, alive, from_step=2) == 1 / 2
    # With every step a learner's own, it is J(T_max) / T_max.
    rollouts = _quadratic_then_linear(0.01, episodes=50, horizon=300)
    assert on_policy_eps(rollouts) == pytest.approx(cumulative_cost(rollouts)[-1].item() / 300, rel=1e-12)


def test_on_policy_eps_refuses_what_it_cannot_measure():
    with pytest.raises(ValueError, match=r"^alive has shape \(2, 3\), the cost \(2, 4\)$"):
        on_policy_eps(torch.zeros(2, 4), torch.ones(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"^no step from step 4 of 4 to measure eps on$"):
        on_policy_eps(torch.zeros(2, 4), from_step=4)


def test_bad_learner_is_refused():
    with pytest.raises(ValueError, match="'bc' or 'dagger'"):
        simulate_chain("gail", eps=0.1, q=0.5, horizon=5, rollouts=2)


def test_chain_env_with_the_library_pieces():
    from tensordict.nn import TensorDictSequential

    from torchrl_il import keys
    from torchrl_il.analysis.chain import ChainEnv, ChainExpert, ExecutionNoise
    from torchrl_il.evaluation import disagreement

    env = ChainEnv(400, horizon=50, generator=torch.Generator().manual_seed(0))
    expert = ChainExpert(env.action_spec_unbatched)
    acting = ChainExpert(env.action_spec_unbatched, action_key=keys.ACTION)
    # The expert itself never leaves the chain and earns the full reward.
    data = env.rollout(50, TensorDictSequential(acting, expert), break_when_any_done=False)
    assert bool((data.get(keys.OBSERVATION)[..., 0] == 1).all())
    assert data.get((keys.NEXT, keys.REWARD)).sum(1).mean().item() == 50
    # With execution noise, mistakes happen at rate eps on the chain and leave it for good.
    noisy = ExecutionNoise(acting, eps=0.05, generator=torch.Generator().manual_seed(1))
    data = env.rollout(50, TensorDictSequential(noisy, expert), break_when_any_done=False)
    cost = disagreement(data.get(keys.ACTION), data.get(keys.EXPERT_ACTION), torch.tensor([-1.0]),
                        torch.tensor([1.0]))
    on_chain = data.get(keys.OBSERVATION)[..., 0] == 1
    assert abs(cost[on_chain].mean().item() - 0.05) < 0.01
    left = ~on_chain[:, 1:] & on_chain[:, :-1]
    assert bool((cost[:, :-1][left] == 1).all())  # every departure is a mistake
    assert not bool((on_chain[:, 1:] & ~on_chain[:, :-1]).any())  # and there is no way back


@pytest.mark.parametrize("eps", [0.0, 0.1])
def test_library_costs_of_the_noisy_expert_are_its_injected_mistakes(eps):
    from tensordict.nn import TensorDictModule, TensorDictSequential

    from torchrl_il import keys
    from torchrl_il.analysis.chain import ChainEnv, ChainExpert, library_costs

    spec = ChainEnv(1, horizon=5).action_spec_unbatched
    expert = ChainExpert(spec)
    acting = TensorDictSequential(expert, TensorDictModule(lambda a: a, in_keys=[keys.EXPERT_ACTION],
                                                           out_keys=[keys.ACTION]))
    cost = library_costs(acting, expert, eps=eps, horizon=20, rollouts=500, seed=0)
    assert cost.shape == (500, 20)
    # On and off the chain a flipped action is a mistake, and nothing else is.
    assert abs(cost.float().mean().item() - eps) < 0.015
