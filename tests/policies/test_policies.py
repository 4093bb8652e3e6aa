import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.data import Bounded, Unbounded

from torchrl_il import keys
from torchrl_il.policies import POLICIES, UniformRandomPolicy, make_policy
from torchrl_il.policies.multimodal import LATENT

OBS = Unbounded(shape=(5,))
ACT = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))


@pytest.mark.parametrize("name", list(POLICIES))
def test_policy_contract(name):
    torch.manual_seed(0)
    policy = make_policy(name, OBS, ACT)
    td = TensorDict({keys.OBSERVATION: torch.randn(6, 5) * 10}, [6])
    latent_dim = getattr(policy, "latent_dim", 0)
    if latent_dim:  # a latent head acts with the latent it holds for the episode
        td.set(LATENT, torch.randn(6, latent_dim))
        td.set(keys.IS_INIT, torch.zeros(6, 1, dtype=torch.bool))
    with set_interaction_type(InteractionType.DETERMINISTIC):
        a1 = policy(td.clone()).get(keys.ACTION)
        a2 = policy(td.clone()).get(keys.ACTION)
    assert a1.shape == (6, 2)
    torch.testing.assert_close(a1, a2)  # the mode is deterministic
    assert (a1 >= ACT.space.low).all() and (a1 <= ACT.space.high).all()
    with set_interaction_type(InteractionType.RANDOM):
        s = policy(td.clone()).get(keys.ACTION)
    assert (s >= ACT.space.low).all() and (s <= ACT.space.high).all()


def test_gaussian_log_prob_finite_inside_bounds():
    policy = make_policy("gaussian", OBS, ACT)
    td = TensorDict({keys.OBSERVATION: torch.randn(4, 5)}, [4])
    dist = policy.get_dist(td)
    inside = torch.tensor([[0.999, -1.99], [0.0, 0.0], [-0.5, 0.49], [0.3, -1.0]])
    assert torch.isfinite(dist.log_prob(inside)).all()


def test_unknown_policy():
    with pytest.raises(ValueError, match="unknown policy 'flow'; valid policies: gaussian, deterministic, mog, cvae"):
        make_policy("flow", OBS, ACT)


def test_random_policy_is_seeded_and_uniform():
    td = TensorDict({keys.OBSERVATION: torch.zeros(20000, 5)}, [20000])
    a = UniformRandomPolicy(ACT, seed=1)(td.clone()).get(keys.ACTION)
    b = UniformRandomPolicy(ACT, seed=1)(td.clone()).get(keys.ACTION)
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(a.mean(0), (ACT.space.low + ACT.space.high) / 2, atol=0.03, rtol=0)
    assert (a >= ACT.space.low).all() and (a <= ACT.space.high).all()
