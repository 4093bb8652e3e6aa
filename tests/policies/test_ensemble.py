"""The ensemble policy's one vmapped call against its members called one after the other, and its
fused acting against the vmapped call."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, TensorDictModule, set_interaction_type
from torch import nn
from torchrl.data import Bounded, Unbounded
from torchrl.modules import MLP

from torchrl_il import keys
from torchrl_il.policies import EnsemblePolicy, make_policy
from torchrl_il.policies.backbones import FEATURES, BackbonePolicy, build_policy
from torchrl_il.policies.deterministic import BoundedTanh
from torchrl_il.policies.ensemble import VectorizedMembers
from torchrl_il.policies.networks import ACTIVATIONS, InputNormalizer, fit_input_normalizers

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


def fitted_members(head: str, angles: str, n: int = 3, num_cells: tuple[int, ...] = (16, 16)) -> list:
    """``n`` members as a run builds them (one after the other), each with its own input statistics.

    ``angles="sincos"`` puts each head behind a backbone; each member's normalizer is
    fitted on differently scaled data, so that a member run with another's buffers shows.
    """
    torch.manual_seed(0)
    policy = {"_target_": HEADS[head], "name": head, "num_cells": list(num_cells)}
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


def _pick(out: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
    return out.get(keys.ACTION), out.get(keys.OBSERVATION)


def plain_members(activation_class: type[nn.Module], n: int = 5) -> list[TensorDictModule]:
    """``n`` deterministic heads as :func:`make_deterministic_policy` builds them, over any
    activation, each with its own random input statistics."""
    torch.manual_seed(0)
    low, high = ACT.space.low, ACT.space.high
    members = []
    for _ in range(n):
        # The default width: narrower layers happen to round alike whether the bias is added apart or not.
        mlp = MLP(in_features=6, out_features=2, num_cells=[256, 256], activation_class=activation_class)
        net = nn.Sequential(nn.Sequential(InputNormalizer(6), mlp), BoundedTanh(low, high))
        net[0][0].loc.copy_(3 * torch.randn(6))
        net[0][0].scale.copy_(5 * torch.rand(6) + 1e-2)
        members.append(TensorDictModule(net, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION]))
    return members


def fused_and_vmapped(together: VectorizedMembers, td: TensorDict, monkeypatch) -> tuple[tuple, tuple]:
    """The call without gradients (which must not reach the vmap) and the vmapped call."""
    with torch.no_grad():
        vmapped = together._vmapped(td, _pick)
        with monkeypatch.context() as patch:
            patch.setattr(together, "_vmapped", lambda *args: pytest.fail("the vmap was called"))
            fused = together(td, _pick)
    return fused, vmapped


@pytest.mark.parametrize("activation_class", [*ACTIVATIONS.values(), nn.SiLU, nn.LeakyReLU, nn.Identity])
def test_acting_without_gradients_skips_the_vmap_and_is_bitwise_its_result(activation_class, monkeypatch):
    together = VectorizedMembers(plain_members(activation_class))
    assert together.fused
    for batch in [(1,), (10,), (16,), (256,), (4, 3), ()]:
        td = TensorDict({keys.OBSERVATION: 4 * torch.randn(*batch, 6)}, batch)
        fused, vmapped = fused_and_vmapped(together, td, monkeypatch)
        assert fused[0].shape == (5, *batch, 2) and fused[1].shape == (5, *batch, 6)
        for got, expected in zip(fused, vmapped):
            assert torch.equal(got, expected), (activation_class, batch)


def test_the_kept_stacks_follow_every_change_of_the_members(monkeypatch):
    members = fitted_members("deterministic", "raw", num_cells=(256, 256))
    together = VectorizedMembers(members)
    td = TensorDict({keys.OBSERVATION: 2 * torch.randn(10, 6)}, [10])
    before, _ = fused_and_vmapped(together, td, monkeypatch)
    assert together._step_arguments()[0][0] is together._step_arguments()[0][0]  # unchanged members: stacked once

    def train_step(optimizer: torch.optim.Optimizer) -> None:
        (actions,) = together(td, lambda out: (out.get(keys.ACTION),))  # with gradients: the vmap
        assert actions.requires_grad
        actions.square().sum().backward()
        optimizer.step()

    others = fitted_members("deterministic", "raw", num_cells=(256, 256))[::-1]
    params = [p for m in members for p in m.parameters()]
    changes = {
        "a fused Adam step (no _version bump)": lambda: train_step(torch.optim.Adam(params, lr=1e-2, fused=True)),
        "a foreach Adam step": lambda: train_step(torch.optim.Adam(params, lr=1e-2, foreach=True)),
        "a buffer replaced (of the same _version)": lambda: setattr(members[0].module[1], "center",
                                                                     torch.full((2,), 0.1)),
        "load_state_dict": lambda: [m.load_state_dict(o.state_dict()) for m, o in zip(members, others)],
        "a normalizer fit": lambda: fit_input_normalizers(members[1], 3 * torch.randn(64, 6)),
        "an in-place write of a buffer": lambda: members[2].module[1].half_width.mul_(0.5),
    }
    for change, apply in changes.items():
        apply()
        fused, vmapped = fused_and_vmapped(together, td, monkeypatch)
        assert not torch.equal(fused[0], before[0]), change
        assert torch.equal(fused[0], vmapped[0]), change
        with torch.no_grad():  # the vmap, which stacks afresh, against the members themselves
            torch.testing.assert_close(vmapped[0], loop_actions(members, td))
        before = fused


def test_members_that_are_not_plain_pieces_are_vmapped():
    dropout = plain_members(nn.ReLU, n=2)
    for member in dropout:
        member.module[0][1].append(nn.Dropout(0.0))
    inplace = plain_members(nn.ReLU, n=2)
    for member in inplace:
        member.module[0][1][1] = nn.ReLU(inplace=True)
    hooked = plain_members(nn.ReLU, n=2)
    hooked[0].module[0][1][0].register_forward_hook(lambda *args: None)
    cases = {"gaussian": fitted_members("gaussian", "raw"), "sincos": fitted_members("deterministic", "sincos"),
             "dropout": dropout, "inplace": inplace, "hooked": hooked}
    for case, members in cases.items():
        together = VectorizedMembers(members)
        assert together.vectorized and not together.fused, case
    plain = VectorizedMembers(plain_members(nn.ReLU, n=2))
    td = TensorDict({keys.OBSERVATION: torch.randn(4, 6)}, [4])
    assert plain(td, _pick)[0].requires_grad  # with gradients (training): the vmap
    with torch.no_grad():  # an input of another dtype than the members': the vmap, which refuses it
        assert plain(td.apply(lambda x: x.double()), _pick) is None
    assert not plain.vectorized


def test_the_ensemble_acts_bitwise_as_its_vmapped_call():
    members = fitted_members("deterministic", "raw", n=5, num_cells=(256, 256))  # as a run builds them
    ensemble = EnsemblePolicy(members, action_spec=ACT)
    assert ensemble._together.fused
    for batch in [1, 10, 16, 256]:
        td = TensorDict({keys.OBSERVATION: 2 * torch.randn(batch, 6)}, [batch])
        with torch.no_grad():
            fused = ensemble(td.clone())
        vmapped = ensemble(td.clone())  # with gradients: the vmap
        assert vmapped.get(keys.ACTION).requires_grad
        for key in (keys.ACTION, keys.ACTION_SPREAD):
            assert torch.equal(fused.get(key), vmapped.get(key).detach()), (key, batch)
    one_by_one = EnsemblePolicy(members, action_spec=ACT, vectorize=False)
    assert not one_by_one._together.fused
    with torch.no_grad():
        torch.testing.assert_close(one_by_one.member_actions(td), loop_actions(members, td))
