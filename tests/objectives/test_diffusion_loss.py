"""The diffusion head's loss: the epsilon-prediction error, by hand and as TorchRL's ``DiffusionBCLoss``."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.modules import DiffusionActor
from torchrl.objectives import DiffusionBCLoss

from torchrl_il import keys
from torchrl_il.objectives import DiffusionLoss
from torchrl_il.policies.multimodal import make_diffusion_policy

OBS = Unbounded(shape=(3,))
WIDE = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))
STEPS = 50


def _policy():
    torch.manual_seed(0)
    policy = make_diffusion_policy(OBS, WIDE, num_cells=(16, 16), diffusion_steps=STEPS)
    policy.normalizer.loc.copy_(torch.tensor([0.5, -1.0, 2.0]))
    policy.normalizer.scale.copy_(torch.tensor([2.0, 0.5, 1.0]))
    return policy


def _alpha_bar(t: int) -> float:
    """The cosine schedule's alpha_bar of timestep ``t``, in closed form (below the capped last step)."""
    def f(s):
        return math.cos((s / STEPS + 0.008) / 1.008 * math.pi / 2) ** 2

    return f(t + 1) / f(0)


def test_the_loss_is_the_hand_computed_noise_prediction_error():
    policy = _policy()
    observation = torch.tensor([[0.0, 0.0, 0.0], [1.0, -2.0, 3.0], [2.5, -1.0, 2.0], [0.5, -1.0, -1.0]])
    action = torch.tensor([[0.0, -0.75], [0.5, 0.25], [-0.9, -1.5], [0.2, 0.0]])
    timestep = torch.tensor([0, 7, 25, 48])
    noise = torch.tensor([[0.3, -1.2], [1.5, 0.1], [-0.7, 0.4], [0.0, 2.0]])
    # By hand: the action onto [-1, 1] by the bounds, the observation standardized,
    # the forward process at each timestep, the network's input laid out [x_t, o, t].
    unit = (action - torch.tensor([0.0, -0.75])) / torch.tensor([1.0, 1.25])
    obs = (observation - torch.tensor([0.5, -1.0, 2.0])) / torch.tensor([2.0, 0.5, 1.0])
    expected = expected_error = 0.0
    for i in range(4):
        a = _alpha_bar(int(timestep[i]))
        noisy = math.sqrt(a) * unit[i] + math.sqrt(1 - a) * noise[i]
        predicted = policy.network(torch.cat([noisy, obs[i], timestep[i:i + 1].float()]))
        expected += (predicted - noise[i]).pow(2).sum() / 8
        clean = ((noisy - math.sqrt(1 - a) * predicted) / math.sqrt(a)).clamp(-1, 1)
        expected_error += ((clean - unit[i]).abs() * torch.tensor([1.0, 1.25])).sum().detach() / 8
    loss, clean_error = policy.denoising_terms(observation, action, timestep, noise)
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(clean_error, expected_error, rtol=1e-5, atol=1e-6)
    # The loss module draws the timesteps, then the noise, and scores the label moved inside the bounds.
    td = TensorDict({keys.OBSERVATION: observation, keys.EXPERT_ACTION: action}, [4])
    torch.manual_seed(3)
    out = DiffusionLoss(policy, label_margin=0.0)(td)
    torch.manual_seed(3)
    drawn_t = torch.randint(0, STEPS, (4,))
    drawn_noise = torch.randn(4, 2)
    replayed = policy.denoising_terms(observation, action, drawn_t, drawn_noise)
    torch.testing.assert_close(out["loss_bc"], replayed[0])
    torch.testing.assert_close(out["action_error"], replayed[1])  # in training mode
    assert out["loss_bc"].requires_grad and not out["action_error"].requires_grad
    assert out["action_error"] > 0


def test_the_loss_is_torchrls_diffusion_bc_loss_on_the_unit_action_and_normalized_observation():
    policy = _policy()
    actor = DiffusionActor(action_dim=2, score_network=policy.network, num_steps=STEPS)
    schedule = actor.module
    schedule.alphas_cumprod.copy_(policy.alphas_cumprod)
    reference = DiffusionBCLoss(actor)
    gen = torch.Generator().manual_seed(1)
    observation = torch.randn(64, 3, generator=gen)
    action = WIDE.space.low + (0.005 + 0.99 * torch.rand(64, 2, generator=gen)) * (WIDE.space.high - WIDE.space.low)
    torch.manual_seed(5)
    ours = DiffusionLoss(policy)(TensorDict({keys.OBSERVATION: observation, keys.EXPERT_ACTION: action}, [64]))
    torch.manual_seed(5)
    theirs = reference(TensorDict({"observation": policy.normalizer(observation),
                                   "action": policy.to_unit(action)}, [64]))
    torch.testing.assert_close(ours["loss_bc"], theirs["loss_diffusion_bc"])


def test_the_action_error_is_the_sampled_actions_error():
    policy = _policy()
    td = TensorDict({keys.OBSERVATION: torch.randn(100, 3), keys.EXPERT_ACTION: torch.zeros(100, 2)}, [100])
    loss = DiffusionLoss(policy).eval()
    torch.manual_seed(4)
    out = loss(td)
    torch.manual_seed(4)
    policy.denoising_terms(td[keys.OBSERVATION], td[keys.EXPERT_ACTION])  # the loss's draws, replayed
    with torch.no_grad():
        sampled = policy.sample(td[keys.OBSERVATION])
    torch.testing.assert_close(out["action_error"], sampled.abs().mean())
