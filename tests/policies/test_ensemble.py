"""The ensemble policy's one vmapped call against its members called one after the other."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.data import Bounded, Unbounded

from torchrl_il import keys
from torchrl_il.policies import EnsemblePolicy, make_policy
from torchrl_il.policies.backbones import FEATURES, BackbonePolicy, build_policy
from torchrl_il.policies.networks import fit_input_normalizers

TASK = "reacher_easy"  # two raw hinge angles among its 6 observation dims
OBS = Unbounded(shape=(6,))
ACT = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))
HEADS = {"deterministic": "torchrl_il.policies.make_deterministic_policy",
         "gaussian": "torchrl_il.policies.make_gaussian_policy"}


def episodes(n: int, seed: int = 0) -> TensorDict:
    """``n`` transitions of one episode: what a backbone's preparation reads, with labels."""
    gen = torch.Generator().manual_seed(seed)
    return TensorDict({keys.OBSERVATION: torch.randn(n, 6, generator=gen),
                       keys.EXPERT_ACTION: torch.rand(n, 2, generator=gen) * 2 - 1,
                       keys.EPISODE: torch.zeros(n, dtype=torch.long), keys.STEP_COUNT: torch.arange(n)[:, None],
                       keys.IS_INIT: (torch.arange(n) == 0)[:, None]}, [n])


def fitted_members(head: str, angles: str, n: int = 3) -> list:
    """``n`` members as a run builds them (one after the other), each with its own input statistics.

    ``angles="sincos"`` puts each head behind a backbone; each member's normalizer is
    fitted on differently scaled data, so that a member run with another's buffers shows.
    """
    torch.manual_seed(0)
    policy = {"_target_": HEADS[head], "name": head, "num_cells": [16, 16]}
    members = [build_policy(policy, OBS, ACT, backbone={"name": "mlp", "angles": angles}, task=TASK)
               for _ in range(n)]
    for i, member in enumerate(members):
        data = episodes(64, seed=i)
        data.set(keys.OBSERVATION, data.get(keys.OBSERVATION) * (i + 1) + i)
        if isinstance(member, BackbonePolicy):
            member.fit_normalizers(member.backbone.prepare(data))
        else:
            assert fit_input_normalizers(member, data.get(keys.OBSERVATION)) == 1
    return members


def loop_actions(members, td: TensorDict) -> torch.Tensor:
    with set_interaction_type(InteractionType.DETERMINISTIC):
        return torch.stack([m(td.copy()).get(keys.ACTION) for m in members])


@pytest.mark.parametrize("angles", ["raw", "sincos"])
@pytest.mark.parametrize("head", list(HEADS))
def test_vmapped_ensemble_acts_as_its_members_one_by_one(head, angles):
    members = fitted_members(head, angles)
    assert isinstance(members[0], BackbonePolicy) == (angles == "sincos")
    ensemble = EnsemblePolicy(members, action_spec=ACT)
    td = TensorDict({keys.OBSERVATION: 2 * torch.randn(16, 6)}, [16])
    with torch.no_grad():
        out = ensemble(td.clone())
        actions = loop_actions(members, td)
        one_by_one = EnsemblePolicy(members, action_spec=ACT, vectorize=False)(td.clone())
    assert ensemble.vectorized
    assert FEATURES not in out.keys()  # the members' intermediate entries stay in their copies
    torch.testing.assert_close(out.get(keys.ACTION), actions.mean(0))
    spread = (actions.std(0, unbiased=False) / (ACT.space.high - ACT.space.low)).amax(-1, keepdim=True)
    torch.testing.assert_close(out.get(keys.ACTION_SPREAD), spread)
    assert out.get(keys.ACTION_SPREAD).shape == (16, 1)
    for key in (keys.ACTION, keys.ACTION_SPREAD):
        torch.testing.assert_close(out.get(key), one_by_one.get(key))
    # Distinct members: the stacked call gave each member its own parameters and statistics.
    assert (actions[0] - actions[1]).abs().max() > 1e-3


def test_the_state_dict_is_the_members_and_loading_it_reaches_the_vmapped_call():
    members = fitted_members("gaussian", "raw")
    ensemble = EnsemblePolicy(members, action_spec=ACT)
    member_keys = list(members[0].state_dict())
    assert list(ensemble.state_dict()) == [f"members.{i}.{k}" for i in range(3) for k in member_keys]
    other = EnsemblePolicy(fitted_members("gaussian", "raw", n=3)[::-1], action_spec=ACT)
    ensemble.load_state_dict(other.state_dict())
    td = TensorDict({keys.OBSERVATION: torch.randn(8, 6)}, [8])
    with torch.no_grad():
        torch.testing.assert_close(ensemble.member_actions(td), other.member_actions(td))
        torch.testing.assert_close(ensemble.member_actions(td), loop_actions(other.members, td))
    assert ensemble.vectorized


def test_members_of_different_architectures_act_one_by_one():
    torch.manual_seed(0)
    members = [make_policy("deterministic", OBS, ACT, num_cells=[8]), make_policy("deterministic", OBS, ACT,
                                                                                 num_cells=[16])]
    ensemble = EnsemblePolicy(members, action_spec=ACT)
    assert not ensemble.vectorized
    td = TensorDict({keys.OBSERVATION: torch.randn(4, 6)}, [4])
    with torch.no_grad():
        torch.testing.assert_close(ensemble.member_actions(td), loop_actions(members, td))


def test_heads_that_draw_random_numbers_act_one_by_one_as_before():
    # A CVAE draws its latent when it acts: no vmap, and the failed vmapped call drew nothing,
    # so the ensemble's actions are the loop's for the same random state.
    torch.manual_seed(0)
    members = [make_policy("cvae", OBS, ACT, num_cells=[8]) for _ in range(2)]
    ensemble = EnsemblePolicy(members, action_spec=ACT)
    td = TensorDict({keys.OBSERVATION: torch.randn(4, 6)}, [4])
    torch.manual_seed(1)
    with torch.no_grad():
        first = ensemble.member_actions(td)
    torch.manual_seed(1)
    with torch.no_grad():
        expected = loop_actions(members, td)
    torch.testing.assert_close(first, expected)
    assert not ensemble.vectorized and "random" in ensemble._together.reason
