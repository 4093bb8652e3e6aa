"""The compounding-error estimators, validated on the chain MDP where the theory is exact."""

import math

import pytest
import torch

from torchrl_il.analysis import (
    bc_worst_case_cost,
    cumulative_cost,
    cumulative_cost_band,
    fit_exponent,
    horizon_grid,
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
