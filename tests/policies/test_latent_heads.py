"""The latent-variable heads (CVAE, amortized SVGD), their losses, and the SVGD direction."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.data import Bounded, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_il import keys
from torchrl_il.objectives import CVAELoss, SVGDLoss, make_loss
from torchrl_il.objectives.stein import median_bandwidth, svgd_direction
from torchrl_il.policies.multimodal import LATENT, CVAEPolicy, SVGDPolicy
from torchrl_il.policies.networks import fit_input_normalizers

OBS = Unbounded(shape=(3,))
ACT = Bounded(-1.0, 1.0, shape=(2,))
WIDE_ACT = Bounded(low=torch.tensor([-1.0, -2.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))
HEADS = {"cvae": CVAEPolicy, "svgd": SVGDPolicy}

# The toy: a constant observation and two diagonal modes.
MODES = torch.tensor([[0.5, 0.5], [-0.5, -0.5]])
WEIGHT_PLUS = 0.7
NOISE = 0.05


def _toy(n: int, generator: torch.Generator) -> TensorDict:
    plus = torch.rand(n, generator=generator) < WEIGHT_PLUS
    action = torch.where(plus[:, None], MODES[0], MODES[1]) + NOISE * torch.randn(n, 2, generator=generator)
    return TensorDict({keys.OBSERVATION: torch.zeros(n, 3), keys.EXPERT_ACTION: action}, [n])


def _toy_log_density(action: torch.Tensor) -> torch.Tensor:
    """The toy's exact log-density of actions."""
    log_n = (-0.5 * ((action.unsqueeze(-2) - MODES) / NOISE).pow(2) - math.log(NOISE) - 0.5 * math.log(2 * math.pi)).sum(-1)
    return torch.logsumexp(log_n + torch.tensor([WEIGHT_PLUS, 1 - WEIGHT_PLUS]).log(), -1)


def _fit(name: str, steps: int, seed: int = 0):
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    policy = HEADS[name](OBS, ACT, num_cells=(64, 64))
    data = _toy(20000, generator)
    fit_input_normalizers(policy, data[keys.OBSERVATION])
    # The CVAE is fitted on its ELBO (kl_weight 1), which the likelihood tests below bound.
    loss = make_loss(policy, **({"kl_weight": 1.0} if name == "cvae" else {}))
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)
    # Decaying the step over the last 40% lets the mode weights settle: the pull of the
    # likelihood on the boundary between the modes is weak next to the noise of the
    # minibatch gradient.
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: min(1.0, 2.5 * (1 - step / steps)))
    for _ in range(steps):
        out = loss(data[torch.randint(0, len(data), (512,), generator=generator)])
        total = sum(value for key, value in out.items() if key.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        schedule.step()
    return policy.eval(), data


@pytest.fixture(scope="module")
def fitted():
    return {"cvae": _fit("cvae", 1000), "svgd": _fit("svgd", 800)}


# -- the SVGD direction, as plain particle updates ----------------------------------
def test_svgd_direction_converges_to_a_gaussian():
    torch.manual_seed(0)
    loc, std = torch.tensor([1.0, -1.0]), torch.tensor([0.5, 1.0])
    z = torch.randn(100, 2)
    for _ in range(500):
        z = z + 0.1 * svgd_direction(z, -(z - loc) / std**2)
    torch.testing.assert_close(z.mean(0), loc, atol=0.1, rtol=0)
    torch.testing.assert_close(z.std(0), std, atol=0.1, rtol=0)


def test_svgd_direction_populates_both_modes_with_their_weights():
    # 0.7 N(-1, 0.5^2) + 0.3 N(1, 0.5^2); four independent particle sets in one batch.
    torch.manual_seed(0)
    means, weights, std = torch.tensor([-1.0, 1.0]), torch.tensor([0.7, 0.3]), 0.5

    def score(z):
        resp = torch.softmax(weights.log() - 0.5 * ((z - means) / std) ** 2, -1)  # [..., 2]
        return (resp * -(z - means) / std**2).sum(-1, keepdim=True)

    z = 1.5 * torch.randn(4, 100, 1)
    for _ in range(500):
        z = z + 0.05 * svgd_direction(z, score(z))
    left = z.squeeze(-1) < 0
    fraction = left.float().mean(-1)
    assert (left.sum(-1) >= 10).all() and ((~left).sum(-1) >= 10).all(), "a mode is empty"
    assert ((fraction - 0.7).abs() < 0.15).all(), fraction
    for particles, is_left in zip(z.squeeze(-1), left):
        assert abs(particles[is_left].mean() + 1) < 0.3 and abs(particles[~is_left].mean() - 1) < 0.3


def test_svgd_direction_is_vectorized_and_matches_the_formula():
    torch.manual_seed(0)
    z, g = torch.randn(3, 5, 8, 2), torch.randn(3, 5, 8, 2)
    phi = svgd_direction(z, g)
    assert phi.shape == z.shape
    # one set, written out term by term
    z0, g0, h = z[1, 2], g[1, 2], median_bandwidth(z[1, 2])
    expected = torch.zeros_like(z0)
    for j in range(8):
        for k in range(8):
            kernel = torch.exp(-(z0[k] - z0[j]).pow(2).sum() / h)
            expected[j] += kernel * g0[k] + kernel * 2 / h * (z0[j] - z0[k])
    torch.testing.assert_close(phi[1, 2], expected / 8)
    # leaving each particle's own term out
    loo = svgd_direction(z, g, leave_one_out=True)
    torch.testing.assert_close(loo[1, 2], (expected - g0) / 7)
    with pytest.raises(ValueError, match="bandwidth must be positive"):
        svgd_direction(z, g, bandwidth=0.0)
    with pytest.raises(ValueError, match="differ in shape"):
        svgd_direction(z, g[..., :1])


# -- the CVAE's bounds on the likelihood ---------------------------------------------
@pytest.mark.parametrize("trained", [False, True], ids=["untrained", "trained"])
def test_cvae_elbo_below_importance_sampled_likelihood(fitted, trained):
    torch.manual_seed(1)
    if trained:
        policy, data = fitted["cvae"]
    else:
        policy, data = CVAEPolicy(OBS, ACT, num_cells=(64, 64)), _toy(256, torch.Generator().manual_seed(1))
    observation, action = data[keys.OBSERVATION][:256], data[keys.EXPERT_ACTION][:256]
    with torch.no_grad():
        elbo = policy.elbo(observation, action)
        estimate = policy.importance_log_likelihood(observation, action, num_samples=1000)
    assert elbo.shape == estimate.shape == (256,)
    gap = elbo - estimate
    assert gap.mean() < 3 * gap.std() / math.sqrt(256), (elbo.mean(), estimate.mean())
    if trained:
        # No model beats the data's own density on average (Gibbs); a good fit comes close.
        excess = estimate - _toy_log_density(action)
        assert excess.mean() < 3 * excess.std() / math.sqrt(256)
        assert excess.mean() > -0.3, excess.mean()


# -- the SVGD head's particles -------------------------------------------------------
def test_svgd_pooled_particles_match_the_prior(fitted):
    # If the model's marginal matches the data, the posteriors average to the prior.
    # Measured over six seeds: pooled mean within 0.05 of 0, std 0.96 to 0.99 per dim.
    policy, data = fitted["svgd"]
    torch.manual_seed(2)
    with torch.no_grad():
        particles = policy.posterior_particles(data[keys.OBSERVATION][:2000], data[keys.EXPERT_ACTION][:2000])
    assert particles.shape == (2000, 16, 2)
    pooled = particles.reshape(-1, 2)
    assert (pooled.mean(0).abs() < 0.15).all(), pooled.mean(0)
    assert ((pooled.std(0) > 0.8) & (pooled.std(0) < 1.2)).all(), pooled.std(0)


# -- the fit to the bimodal toy ------------------------------------------------------
@pytest.mark.parametrize("name", list(HEADS))
def test_head_reproduces_both_modes_and_commits_to_one(fitted, name):
    policy, _ = fitted[name]
    torch.manual_seed(3)
    with torch.no_grad():
        samples = policy.sample(torch.zeros(4000, 3), num_samples=None)
        committed = policy.act(torch.zeros(200, 3), torch.randn(200, policy.latent_dim))
    distance = torch.cdist(samples, MODES)
    nearest = distance.argmin(-1)
    weight_plus = (nearest == 0).float().mean()
    assert abs(weight_plus - WEIGHT_PLUS) < 0.08, weight_plus
    for mode in range(2):
        assert (samples[nearest == mode].mean(0) - MODES[mode]).norm() < 0.12, mode
    assert (distance.min(-1).values > 0.25).float().mean() < 0.1, "samples between the modes"
    near_a_mode = torch.cdist(committed, MODES).min(-1).values < 0.25
    assert near_a_mode.float().mean() >= 0.9, near_a_mode.float().mean()


# -- the TensorDict interface and the options ----------------------------------------
@pytest.mark.parametrize("name", list(HEADS))
def test_latent_is_drawn_on_init_and_carried(name):
    torch.manual_seed(0)
    policy = HEADS[name](OBS, WIDE_ACT, num_cells=(16,))
    observation = torch.randn(6, 3)
    td = TensorDict({keys.OBSERVATION: observation, keys.IS_INIT: torch.ones(6, 1, dtype=torch.bool)}, [6])
    with set_interaction_type(InteractionType.DETERMINISTIC):
        first = policy(td)
        latent = first.get((keys.NEXT, *LATENT))
        assert latent.shape == (6, 2)
        carried = TensorDict(
            {keys.OBSERVATION: observation, keys.IS_INIT: torch.zeros(6, 1, dtype=torch.bool), LATENT: latent}, [6]
        )
        a1 = policy(carried.clone()).get(keys.ACTION)
        a2 = policy(carried.clone()).get(keys.ACTION)
        reset = policy(carried.clone().set(keys.IS_INIT, torch.ones(6, 1, dtype=torch.bool)))
    torch.testing.assert_close(a1, a2)
    torch.testing.assert_close(a1, first.get(keys.ACTION))
    torch.testing.assert_close(carried.get(LATENT), latent)
    assert not torch.allclose(reset.get((keys.NEXT, *LATENT)), latent)  # a reset redraws
    with set_interaction_type(InteractionType.RANDOM):
        sampled = policy(carried.clone()).get(keys.ACTION)
    low, high = WIDE_ACT.space.low, WIDE_ACT.space.high
    assert ((sampled >= low) & (sampled <= high)).all() and ((a1 >= low) & (a1 <= high)).all()
    assert isinstance(policy.make_primer(), TensorDictPrimer)
    with pytest.raises(NotImplementedError):
        policy.log_prob(observation, a1)


@pytest.mark.parametrize(
    ("factory", "options", "message"),
    [
        (SVGDPolicy, {"num_particles": 4}, "num_particles"),
        (SVGDPolicy, {"latent_dim": 0}, "latent_dim"),
        (SVGDPolicy, {"encoder_noise_dim": 0}, "encoder_noise_dim"),
        (CVAEPolicy, {"latent_dim": 0}, "latent_dim"),
        (CVAEPolicy, {"scale_lb": 0.0}, "scale_lb"),
        (CVAEPolicy, {"activation": "swish"}, "activation"),
    ],
)
def test_bad_options_raise(factory, options, message):
    with pytest.raises(ValueError, match=message):
        factory(OBS, ACT, **options)


def test_make_loss_builds_each_heads_loss_with_its_options():
    cvae = CVAEPolicy(OBS, WIDE_ACT, num_cells=(16,))
    assert isinstance(make_loss(cvae), CVAELoss) and make_loss(cvae).kl_weight == 0.25
    assert make_loss(cvae, kl_weight=1.0).kl_weight == 1.0
    with pytest.raises(ValueError, match="kl_weight"):
        CVAELoss(cvae, kl_weight=-1.0)
    with pytest.raises(ValueError, match="unknown option 'bandwidth' of CVAELoss; valid options: kl_weight"):
        make_loss(cvae, bandwidth=1.0)
    svgd = SVGDPolicy(OBS, WIDE_ACT, num_cells=(16,), num_particles=10)
    assert isinstance(make_loss(svgd), SVGDLoss) and make_loss(svgd, bandwidth=0.5).bandwidth == 0.5
    with pytest.raises(ValueError, match="bandwidth must be positive"):
        make_loss(svgd, bandwidth=-1.0)
    assert svgd.posterior_particles(torch.zeros(4, 3), torch.zeros(4, 2)).shape == (4, 10, 2)


def test_cvae_loss_is_the_weighted_negative_elbo():
    torch.manual_seed(0)
    policy = CVAEPolicy(OBS, WIDE_ACT, num_cells=(16,))
    td = TensorDict({keys.OBSERVATION: torch.randn(64, 3), keys.EXPERT_ACTION: WIDE_ACT.rand((64,))}, [64])
    out = CVAELoss(policy, kl_weight=0.5)(td)
    assert set(out.keys()) == {"loss_bc", "kl", "reconstruction", "action_error"}
    torch.testing.assert_close(out["loss_bc"], -out["reconstruction"] + 0.5 * out["kl"])
    assert out["loss_bc"].requires_grad and not out["kl"].requires_grad and not out["reconstruction"].requires_grad
    assert out["kl"] >= 0


def test_svgd_loss_trains_encoder_and_decoder_separately():
    torch.manual_seed(0)
    policy = SVGDPolicy(OBS, WIDE_ACT, num_cells=(16,))
    td = TensorDict({keys.OBSERVATION: torch.randn(64, 3), keys.EXPERT_ACTION: WIDE_ACT.rand((64,))}, [64])
    out = SVGDLoss(policy)(td)
    assert set(out.keys()) == {"loss_bc", "loss_encoder", "particle_spread", "action_error"}
    assert not out["particle_spread"].requires_grad and out["particle_spread"] > 0
    out["loss_encoder"].backward(retain_graph=True)
    assert all(p.grad is None for p in policy.decoder.parameters())  # the score holds the decoder fixed
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.encoder.parameters())
    policy.zero_grad(set_to_none=True)
    out["loss_bc"].backward()
    assert all(p.grad is None for p in policy.encoder.parameters())  # the decoder sees detached particles
    assert policy.decoder.raw_scale.grad is not None
