"""Training on action chunks: the targets are the next k labels of the episode, masked past its end."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded

from torchrl_il import keys
from torchrl_il.objectives import ActionChunkLoss, BackboneLoss, chunk_targets, make_loss
from torchrl_il.policies import make_policy
from torchrl_il.policies.backbones import build_policy
from torchrl_il.trainers import LossData, make_replay_buffer

OBS = Unbounded(shape=(3,))
ACT = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))


def _episodes(lengths, *, gap_at=None):
    """Flat transitions of episodes of ``lengths``, labels ``[100 * episode + step, -step]``
    (kept inside the bounds by the tests that score them); ``gap_at=(episode, step)`` drops
    that step, as a takeover labelled from mid-episode leaves a gap in the step count."""
    rows = [(e, t) for e, n in enumerate(lengths) for t in range(n) if (e, t) != gap_at]
    episode = torch.tensor([e for e, _ in rows])
    step = torch.tensor([t for _, t in rows])
    label = torch.stack([100.0 * episode + step, -step.float()], -1)
    return TensorDict({keys.OBSERVATION: torch.randn(len(rows), 3), keys.EXPERT_ACTION: label,
                       keys.EPISODE: episode, keys.STEP_COUNT: step.unsqueeze(-1)}, [len(rows)])


def _by_hand(data, k):
    """The chunk of each transition by a loop: the labels of the next k steps of its stretch."""
    episode, step = data.get(keys.EPISODE).tolist(), data.get(keys.STEP_COUNT).squeeze(-1).tolist()
    label = data.get(keys.EXPERT_ACTION)
    targets, pads = [], []
    for i in range(len(episode)):
        chunk, pad, last = [], [], i
        for j in range(k):
            inside = (i + j < len(episode) and episode[i + j] == episode[i] and step[i + j] == step[i] + j)
            last = i + j if inside else last
            chunk.append(label[last])
            pad.append(not inside)
        targets.append(torch.stack(chunk))
        pads.append(pad)
    return torch.stack(targets), torch.tensor(pads)


@pytest.mark.parametrize("k", [1, 3, 5])
def test_chunk_targets_are_the_next_k_labels_masked_at_episode_ends(k):
    data = _episodes([5, 2, 4], gap_at=(2, 1))
    out = chunk_targets(data, k)
    targets, pads = _by_hand(data, k)
    assert torch.equal(out.get(keys.EXPERT_ACTION_CHUNK), targets)
    assert torch.equal(out.get(keys.CHUNK_IS_PAD), pads)
    # Spelled out for k = 3 on the first episode's last steps and across the gap.
    if k == 3:
        assert out.get(keys.EXPERT_ACTION_CHUNK)[3, :, 0].tolist() == [3.0, 4.0, 4.0]
        assert out.get(keys.CHUNK_IS_PAD)[3].tolist() == [False, False, True]
        # Episode 2 lost step 1: step 0 is a stretch of its own, steps 2 and 3 another.
        assert out.get(keys.CHUNK_IS_PAD)[7].tolist() == [False, True, True]
        assert out.get(keys.EXPERT_ACTION_CHUNK)[8, :, 0].tolist() == [202.0, 203.0, 203.0]
    assert keys.EXPERT_ACTION_CHUNK not in data.keys()  # a shallow copy: the data is left as it was


def _scaled(data):
    """The episodes' labels squeezed inside ACT's bounds, the same order kept."""
    data = data.clone()
    label = data.get(keys.EXPERT_ACTION)
    data.set(keys.EXPERT_ACTION, torch.stack([torch.tanh(label[:, 0] / 300), -0.2 * torch.tanh(label[:, 1])], -1))
    return data


@pytest.mark.parametrize("name", ["gaussian", "deterministic"])
def test_padded_steps_add_nothing_and_the_mean_is_over_the_others(name):
    torch.manual_seed(0)
    policy = make_policy(name, OBS, ACT, chunk=4, num_cells=(16,))
    loss = make_loss(policy)
    assert isinstance(loss, ActionChunkLoss)
    batch = loss.prepare(_scaled(_episodes([6, 3]))).select(*loss.in_keys)
    pad = batch.get(keys.CHUNK_IS_PAD)
    assert bool(pad.any()) and bool((~pad).any())
    out = loss(batch)
    # By hand: each step's own term (the squared error summed over the action, or the
    # negative log-likelihood), averaged over the steps inside their episode.
    target = batch.get(keys.EXPERT_ACTION_CHUNK)
    if name == "deterministic":
        per_step = (policy.head.module(batch.get(keys.OBSERVATION)) - target).pow(2).sum(-1)
    else:
        dist = policy.head.get_dist(batch.select(keys.OBSERVATION).clone())
        inset = 1e-3 * (ACT.space.high - ACT.space.low) / 2
        per_step = -dist.log_prob(torch.minimum(torch.maximum(target, ACT.space.low + inset), ACT.space.high - inset))
    assert per_step.shape == (9, 4)
    expected = per_step[~pad].mean()
    torch.testing.assert_close(out["loss_bc"], expected, rtol=1e-5, atol=1e-6)
    # Any label at a padded step: the same loss and the same gradient.
    out["loss_bc"].backward()
    grads = [p.grad.clone() for p in loss.parameters()]
    loss.zero_grad()
    moved = batch.clone()
    moved.set(keys.EXPERT_ACTION_CHUNK, torch.where(pad.unsqueeze(-1), torch.full_like(target, 0.3), target))
    again = loss(moved)
    again["loss_bc"].backward()
    assert torch.equal(again["loss_bc"], out["loss_bc"])
    assert all(torch.equal(g, p.grad) for g, p in zip(grads, loss.parameters()))


def test_the_diffusion_loss_averages_the_noise_error_over_the_steps_inside_the_episode():
    torch.manual_seed(0)
    policy = make_policy("diffusion", OBS, ACT, chunk=3, num_cells=(16,))
    loss = make_loss(policy)
    batch = loss.prepare(_scaled(_episodes([4, 2]))).select(*loss.in_keys)
    pad = batch.get(keys.CHUNK_IS_PAD)
    torch.manual_seed(1)
    out = loss(batch)
    # The same draws by hand: the timesteps, then the noise, over the flattened chunk.
    head = policy.head
    torch.manual_seed(1)
    target = batch.get(keys.EXPERT_ACTION_CHUNK).flatten(-2)
    inset = 1e-3 * head.half_width
    target = torch.minimum(torch.maximum(target, head.center - head.half_width + inset),
                           head.center + head.half_width - inset)
    u, obs = head.to_unit(target), head.normalizer(batch.get(keys.OBSERVATION))
    t = torch.randint(0, head.diffusion_steps, (6,))
    noise = torch.randn_like(u)
    alpha_bar = head.alphas_cumprod[t].unsqueeze(-1)
    predicted = head.predict_noise(alpha_bar.sqrt() * u + (1 - alpha_bar).sqrt() * noise, obs, t)
    per_step = (predicted - noise).pow(2).reshape(6, 3, 2).mean(-1)
    torch.testing.assert_close(out["loss_bc"], per_step[~pad].mean(), rtol=1e-5, atol=1e-7)
    assert not torch.allclose(out["loss_bc"], per_step.mean())


def test_the_buffer_stores_the_chunks_as_columns_and_extends_with_them():
    policy = make_policy("deterministic", OBS, ACT, chunk=3, num_cells=(8,))
    loss = make_loss(policy)
    first, later = _scaled(_episodes([4])), _scaled(_episodes([2, 3]))
    buffer = make_replay_buffer(first, loss, batch_size=4, room=5)
    assert set(buffer.storage._storage.keys()) - {"index"} == {keys.OBSERVATION, keys.EXPERT_ACTION_CHUNK,
                                                              keys.CHUNK_IS_PAD}
    buffer.extend(LossData.of(loss).prepared(later).select(*loss.in_keys))
    stored = buffer.storage._storage[:9]
    # The round's data makes its own chunks: nothing crosses from one extension into the next.
    assert stored.get(keys.CHUNK_IS_PAD)[3].tolist() == [False, True, True]
    assert stored.get(keys.CHUNK_IS_PAD)[4].tolist() == [False, False, True]


def test_a_head_of_chunks_behind_a_history_backbone_trains_on_chunks_of_its_features():
    head = {"_target_": "torchrl_il.policies.make_deterministic_policy", "name": "deterministic",
            "num_cells": [8], "chunk": 3, "execute": 2}
    policy = build_policy(head, OBS, ACT, backbone={"name": "history", "length": 2})
    loss = make_loss(policy)
    assert isinstance(loss, BackboneLoss) and isinstance(loss.head_loss, ActionChunkLoss)
    assert set(loss.in_keys) == {keys.EXPERT_ACTION_CHUNK, keys.CHUNK_IS_PAD, "features"}
    batch = loss.prepare(_scaled(_episodes([4, 2]))).select(*loss.in_keys)
    assert batch.get("features").shape == (6, 6) and batch.get(keys.CHUNK_IS_PAD)[3].tolist() == [False, True, True]
    assert loss(batch)["loss_bc"].isfinite()


def test_heads_without_chunks_refuse_chunked_labels():
    policy = make_policy("mog", OBS, ACT, num_cells=(8,))
    data = TensorDict({keys.OBSERVATION: torch.zeros(2, 3), keys.EXPERT_ACTION: torch.zeros(2, 2),
                       keys.CHUNK_IS_PAD: torch.zeros(2, 1, dtype=torch.bool)}, [2])
    with pytest.raises(ValueError, match="MoGLoss does not train action chunks; the heads that take them: "
                                         "gaussian, deterministic, diffusion, act"):
        make_loss(policy)(data)
