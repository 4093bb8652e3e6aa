"""The diffusion head: its schedule, its fit of a two-mode toy, its acting rules and its moving average."""

from __future__ import annotations

import io
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.data import Bounded, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_il import keys
from torchrl_il.objectives import DiffusionLoss, make_loss
from torchrl_il.policies.multimodal import LATENT, DiffusionPolicy, make_diffusion_policy
from torchrl_il.policies.multimodal.diffusion import cosine_beta_schedule, ddim_timesteps
from torchrl_il.trainers import BCTrainer, make_replay_buffer

OBS = Unbounded(shape=(3,))
WIDE = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))

# The toy: a constant observation and a one-dimensional action with two modes.
TOY_ACT = Bounded(-1.0, 1.0, shape=(1,))
MODES = (0.5, -0.5)
WEIGHT_PLUS = 0.7
NOISE = 0.05


def _toy(n: int, generator: torch.Generator) -> TensorDict:
    plus = torch.rand(n, generator=generator) < WEIGHT_PLUS
    action = torch.where(plus, MODES[0], MODES[1]) + NOISE * torch.randn(n, generator=generator)
    return TensorDict({keys.OBSERVATION: torch.zeros(n, 3), keys.EXPERT_ACTION: action[:, None]}, [n])


@pytest.fixture(scope="module")
def fitted() -> DiffusionPolicy:
    """The head fitted to the toy: 1500 steps of batch 256, the step decayed over the last 60%.

    Measured over four seeds: DDIM with 100 steps gives the upper mode a weight of 0.68
    to 0.71 (true 0.7), with at most 1.4% of the samples between the modes; the
    deterministic rule (10 steps) lands within 0.2 of a mode in 96% to 99.5% of 200 episodes.
    """
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    policy = make_diffusion_policy(OBS, TOY_ACT, num_cells=(128, 128), ema=0.99)
    loss = make_loss(policy)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)
    steps = 1500
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: min(1.0, 2.5 * (1 - step / steps)))
    for _ in range(steps):
        out = loss(_toy(256, generator))
        optimizer.zero_grad()
        out["loss_bc"].backward()
        optimizer.step()
        policy.after_optimizer_step()
        schedule.step()
    return policy.eval()


def _with_ddim_steps(policy: DiffusionPolicy, ddim_steps: int) -> DiffusionPolicy:
    other = make_diffusion_policy(OBS, TOY_ACT, num_cells=(128, 128), ddim_steps=ddim_steps)
    other.load_state_dict(policy.state_dict())
    return other.eval()


# -- the schedule ------------------------------------------------------------------------
def test_the_schedule_is_the_squared_cosine_one():
    steps = 100
    alpha_bar = torch.cumprod(1 - cosine_beta_schedule(steps).double(), 0)

    def f(t):
        return math.cos((t / steps + 0.008) / 1.008 * math.pi / 2) ** 2

    for t in (0, 10, 50, 98):  # alpha_bar of timestep t is f(t + 1) / f(0); the last beta is capped
        assert alpha_bar[t].item() == pytest.approx(f(t + 1) / f(0), rel=1e-5)
    assert cosine_beta_schedule(steps)[-1].item() == pytest.approx(0.999)
    policy = make_diffusion_policy(OBS, WIDE, num_cells=(8,))
    torch.testing.assert_close(policy.alphas_cumprod, alpha_bar.float())
    assert ddim_timesteps(100, 10) == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    assert ddim_timesteps(100, 100) == list(range(99, -1, -1))
    assert ddim_timesteps(10, 3) == [9, 6, 2]  # round(10 - 10 k / 3) - 1


# -- the fit of the toy --------------------------------------------------------------
def test_ddim_with_many_steps_recovers_both_modes_with_their_weights(fitted):
    policy = _with_ddim_steps(fitted, 100)
    torch.manual_seed(1)
    with torch.no_grad():
        samples = policy.sample(torch.zeros(3), 4000).squeeze(-1)
    plus = samples > 0
    assert abs(plus.float().mean().item() - WEIGHT_PLUS) < 0.1, plus.float().mean()
    assert plus.sum() > 400 and (~plus).sum() > 400, "a mode is missing"
    assert abs(samples[plus].mean().item() - MODES[0]) < 0.1
    assert abs(samples[~plus].mean().item() - MODES[1]) < 0.1
    assert (samples.abs() < 0.25).float().mean() < 0.05, "samples between the modes"


def test_the_deterministic_rule_holds_one_mode_per_episode(fitted):
    episodes = 200
    observation = torch.zeros(episodes, 3)
    start = TensorDict({keys.OBSERVATION: observation, keys.IS_INIT: torch.ones(episodes, 1, dtype=torch.bool)},
                       [episodes])
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        first = fitted(start)
        noise = first.get((keys.NEXT, *LATENT))
        actions = [first.get(keys.ACTION)]
        for _ in range(3):  # later steps of the same episodes, the noise carried
            step = TensorDict({keys.OBSERVATION: observation, keys.IS_INIT: torch.zeros(episodes, 1, dtype=torch.bool),
                               LATENT: noise}, [episodes])
            actions.append(fitted(step).get(keys.ACTION))
            torch.testing.assert_close(step.get((keys.NEXT, *LATENT)), noise)
    for later in actions[1:]:
        assert torch.equal(later, actions[0])  # the same state, the same action, all episode long
    action = actions[0].squeeze(-1)
    near = torch.stack([(action - m).abs() for m in MODES]).min(0).values < 0.2
    assert near.float().mean() >= 0.9, near.float().mean()  # in a mode, not between
    # Not the zero latent: the episodes' noise differs, and both modes are held by some.
    assert noise.std() > 0.5
    assert (action > 0.3).sum() >= 20 and (action < -0.3).sum() >= 20


def test_sampling_draws_fresh_noise_every_step(fitted):
    torch.manual_seed(2)
    td = TensorDict({keys.OBSERVATION: torch.zeros(500, 3), keys.IS_INIT: torch.zeros(500, 1, dtype=torch.bool),
                     LATENT: torch.zeros(500, 1)}, [500])
    with torch.no_grad(), set_interaction_type(InteractionType.RANDOM):
        a = fitted(td.clone()).get(keys.ACTION)
        b = fitted(td.clone()).get(keys.ACTION)
    assert (a != b).float().mean() > 0.9
    assert 0.55 < (a > 0).float().mean() < 0.85  # samples of both modes, not the held zero noise's decoding


# -- the noise state ------------------------------------------------------------------
def test_the_noise_is_redrawn_only_where_an_episode_starts():
    policy = make_diffusion_policy(OBS, WIDE, num_cells=(16,))
    held = torch.randn(4, 2)
    is_init = torch.tensor([[True], [False], [True], [False]])
    td = TensorDict({keys.OBSERVATION: torch.randn(4, 3), keys.IS_INIT: is_init, LATENT: held.clone()}, [4])
    with set_interaction_type(InteractionType.DETERMINISTIC):
        out = policy(td)
    noise = out.get((keys.NEXT, *LATENT))
    torch.testing.assert_close(noise[1::2], held[1::2])  # carried where the episode goes on
    assert (noise[0::2] != held[0::2]).all()  # redrawn where it starts
    low, high = WIDE.space.low, WIDE.space.high
    assert ((out.get(keys.ACTION) >= low) & (out.get(keys.ACTION) <= high)).all()
    assert isinstance(policy.make_primer(), TensorDictPrimer)
    # The noise comes from the policy's own seeded generator, not from torch's global one.
    start = TensorDict({keys.OBSERVATION: torch.zeros(3, 3), keys.IS_INIT: torch.ones(3, 1, dtype=torch.bool)}, [3])

    def first_noise(seed: int) -> torch.Tensor:
        torch.manual_seed(seed + 100)
        return make_diffusion_policy(OBS, WIDE, num_cells=(16,), seed=seed)(start.clone()).get((keys.NEXT, *LATENT))

    torch.testing.assert_close(first_noise(0), first_noise(0))
    assert not torch.allclose(first_noise(0), first_noise(1))
    with pytest.raises(NotImplementedError):
        policy.log_prob(torch.zeros(1, 3), torch.zeros(1, 2))


# -- the moving average ---------------------------------------------------------------
def _batch(n: int) -> TensorDict:
    gen = torch.Generator().manual_seed(0)
    return TensorDict({keys.OBSERVATION: torch.randn(n, 3, generator=gen),
                       keys.EXPERT_ACTION: WIDE.space.low + torch.rand(n, 2, generator=gen) * 1.9}, [n])


def test_the_trainer_updates_the_moving_average_and_the_policy_acts_with_it():
    torch.manual_seed(0)
    policy = make_diffusion_policy(OBS, WIDE, num_cells=(16, 16), ema=0.9)
    initial = {name: p.detach().clone() for name, p in policy.network.named_parameters()}
    loss = make_loss(policy)
    trainer = BCTrainer(loss, make_replay_buffer(_batch(200), loss, batch_size=32), progress=False)
    assert not list(policy.ema_network.parameters())  # buffers: no optimizer or gradient reaches them
    trainer.train(40)
    assert policy.ema_updates.item() == 40
    averaged = dict(policy.ema_network.named_buffers())
    for name, param in policy.network.named_parameters():
        assert not torch.allclose(averaged[name], param), name  # behind the trained weights
        assert not torch.allclose(averaged[name], initial[name]), name  # and moved from the initial ones
    observation, noise = torch.randn(5, 3), torch.randn(5, 2)
    with torch.no_grad():
        acted = policy.act(observation, noise)
        for param in policy.network.parameters():
            param.add_(1.0)  # the trained weights do not act
        torch.testing.assert_close(policy.act(observation, noise), acted)
        for name, buffer in policy.ema_network.named_buffers():
            buffer.copy_(dict(policy.network.named_parameters())[name])
        assert not torch.allclose(policy.act(observation, noise), acted)  # the averaged ones do
    # A checkpoint keeps the average and its count, read back without running code.
    file = io.BytesIO()
    torch.save(policy.state_dict(), file)
    file.seek(0)
    state = torch.load(file, weights_only=True)
    assert "ema_updates" in state and any(k.startswith("ema_network.") for k in state)
    restored = make_diffusion_policy(OBS, WIDE, num_cells=(16, 16), ema=0.9)
    restored.load_state_dict(state)
    with torch.no_grad():
        torch.testing.assert_close(restored.act(observation, noise), policy.act(observation, noise))


def test_the_moving_average_warms_up_then_decays_at_its_rate():
    policy = make_diffusion_policy(OBS, WIDE, num_cells=(8,), ema=0.995)
    before = policy.ema_network.mlp[0].weight.clone()
    with torch.no_grad():
        policy.network.mlp[0].weight.add_(1.0)
    theta = policy.network.mlp[0].weight.detach().clone()
    policy.after_optimizer_step()  # decay min(0.995, 1 / 10)
    torch.testing.assert_close(policy.ema_network.mlp[0].weight, 0.1 * before + 0.9 * theta)
    policy.ema_updates.fill_(10_000)
    previous = policy.ema_network.mlp[0].weight.clone()
    policy.after_optimizer_step()  # decay 0.995
    torch.testing.assert_close(policy.ema_network.mlp[0].weight, 0.995 * previous + 0.005 * theta)
    plain = make_diffusion_policy(OBS, WIDE, num_cells=(8,), ema=0.0)
    with torch.no_grad():
        plain.network.mlp[0].weight.add_(1.0)
    plain.after_optimizer_step()
    torch.testing.assert_close(plain.ema_network.mlp[0].weight, plain.network.mlp[0].weight)


# -- the options --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"ddim_steps": 0}, r"ddim_steps must be in \[1, diffusion_steps=100\], got 0"),
        ({"ddim_steps": 11, "diffusion_steps": 10}, r"ddim_steps must be in \[1, diffusion_steps=10\]"),
        ({"diffusion_steps": 0}, "diffusion_steps must be at least 1, got 0"),
        ({"ema": 1.0}, r"ema must be in \[0, 1\)"),
        ({"activation": "swish"}, "activation"),
    ],
)
def test_bad_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        make_diffusion_policy(OBS, WIDE, num_cells=(8,), **options)


def test_make_loss_picks_the_diffusion_loss():
    policy = make_diffusion_policy(OBS, WIDE, num_cells=(8,))
    loss = make_loss(policy)
    assert type(loss) is DiffusionLoss
    with pytest.raises(ValueError, match="unknown option 'kl_weight' of DiffusionLoss; valid options: none"):
        make_loss(policy, kl_weight=1.0)
