"""A conditional denoising diffusion head over the action, acting by DDIM from noise held per episode.

The head is the state-based Diffusion Policy of Chi et al. (2023, "Diffusion Policy:
Visuomotor policy learning via action diffusion") with an MLP noise-prediction
network: actions, mapped onto the unit box ``[-1, 1]^d`` by the bounds, are noised by
the DDPM forward process (Ho, Jain and Abbeel, 2020) under the squared-cosine schedule
of Nichol and Dhariwal (2021), and the network ``eps(x_t, o, t)`` is trained to predict
the noise (:class:`~torchrl_il.objectives.DiffusionLoss`). It acts by DDIM (Song, Meng
and Ermon, 2021): ``ddim_steps`` deterministic denoising steps from an initial noise
``x_T``, with an exponential moving average of the network's weights.

What it takes from TorchRL: the layout of the noise-prediction network's input,
``[x_t, o, t]`` (that of ``torchrl.modules.DiffusionActor``'s score network, so the
network plugs into it), and the loss, ``torchrl.objectives.DiffusionBCLoss``'s
epsilon-prediction error (the tests check the two equal). What it does not take:
``DiffusionActor`` acts by the whole DDPM chain under a linear schedule, and
deterministically from the zero latent, which lands between the modes of a multimodal
expert; it has no action bounds, no observation statistics and no moving average.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP

from torchrl_il import keys
from torchrl_il.policies.multimodal.base import MultimodalPolicy
from torchrl_il.policies.networks import ACTIVATIONS

__all__ = [
    "DiffusionPolicy",
    "NoisePredictionNetwork",
    "cosine_beta_schedule",
    "ddim_timesteps",
    "make_diffusion_policy",
    "timestep_embedding",
]


def cosine_beta_schedule(steps: int, *, offset: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """The squared-cosine noise schedule of Nichol and Dhariwal (2021), ``[steps]`` betas.

    ``alpha_bar(t) = cos^2((t / T + s) / (1 + s) * pi / 2)`` and
    ``beta_t = 1 - alpha_bar(t + 1) / alpha_bar(t)``, capped at ``max_beta`` (the last
    step would otherwise be 1), computed in float64.

    Example:
        >>> betas = cosine_beta_schedule(100)
        >>> betas.shape, bool((betas[1:] >= betas[:-1]).all()), round(betas[-1].item(), 3)
        (torch.Size([100]), True, 0.999)
    """
    if steps < 1:
        raise ValueError(f"diffusion_steps must be at least 1, got {steps}")
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    alpha_bar = torch.cos((t + offset) / (1 + offset) * math.pi / 2) ** 2
    return (1 - alpha_bar[1:] / alpha_bar[:-1]).clamp(max=max_beta).float()


def ddim_timesteps(diffusion_steps: int, ddim_steps: int) -> list[int]:
    """The ``ddim_steps`` timesteps DDIM visits, from the last (pure noise) down.

    Evenly spaced and ending on the last timestep ("trailing" spacing, Lin et al.,
    2024, "Common diffusion noise schedules and sample steps are flawed"), so that the
    first step starts where the initial noise is drawn.

    Example:
        >>> ddim_timesteps(100, 10)
        [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    """
    if not 1 <= ddim_steps <= diffusion_steps:
        raise ValueError(f"ddim_steps must be in [1, diffusion_steps={diffusion_steps}], got {ddim_steps}")
    return [round(diffusion_steps - k * diffusion_steps / ddim_steps) - 1 for k in range(ddim_steps)]


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """The sinusoidal embedding of timesteps ``t [*B, 1]`` (Vaswani et al., 2017), ``[*B, dim]``."""
    half = dim // 2
    frequencies = torch.exp(torch.arange(half, dtype=t.dtype, device=t.device) * (-math.log(10_000.0) / half))
    angles = t * frequencies
    return torch.cat([angles.sin(), angles.cos()], -1)


class NoisePredictionNetwork(nn.Module):
    """``eps(x_t, o, t)``: an MLP over the noisy action, the observation and the timestep's embedding.

    Its input is laid out as ``torchrl.modules.DiffusionActor``'s score network's,
    ``[x_t, o, t]`` along the last dimension with ``t`` the raw timestep; the timestep
    is replaced by its sinusoidal embedding before the MLP.

    Args:
        obs_dim: size of the (normalized) observation or features.
        act_dim: size of the action.

    Keyword Args:
        num_cells: hidden layer widths.
        activation: hidden activation.
        embedding_dim: size of the timestep's embedding (even).

    Example:
        >>> net = NoisePredictionNetwork(3, 2, num_cells=(16,))
        >>> net(torch.zeros(5, 2 + 3 + 1)).shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        num_cells: Sequence[int] = (256, 256),
        activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
        embedding_dim: int = 32,
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; valid choices: {', '.join(ACTIVATIONS)}")
        if embedding_dim < 2 or embedding_dim % 2:
            raise ValueError(f"embedding_dim must be an even number of at least 2, got {embedding_dim}")
        self.embedding_dim = embedding_dim
        self.mlp = MLP(
            in_features=act_dim + obs_dim + embedding_dim,
            out_features=act_dim,
            num_cells=list(num_cells),
            activation_class=ACTIVATIONS[activation],
        )

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        action_and_observation, t = inputs[..., :-1], inputs[..., -1:]
        return self.mlp(torch.cat([action_and_observation, timestep_embedding(t, self.embedding_dim)], -1))


def _frozen_copy(module: nn.Module) -> nn.Module:
    """A copy of ``module`` whose parameters are buffers: no optimizer or gradient sees them."""
    copied = copy.deepcopy(module)
    for sub in copied.modules():
        for name, param in list(sub._parameters.items()):
            del sub._parameters[name]
            sub.register_buffer(name, None if param is None else param.detach().clone())
    return copied


class DiffusionPolicy(MultimodalPolicy):
    """A conditional DDPM over unit-box actions, trained by noise prediction, acting by DDIM.

    Training (:meth:`denoising_terms`): ``x_t = sqrt(alpha_bar_t) u + sqrt(1 - alpha_bar_t) eps``
    for the label ``u`` in the unit box, a timestep ``t`` uniform over the
    ``diffusion_steps`` and ``eps ~ N(0, I)``; the loss is ``|eps - eps_theta(x_t, o, t)|^2``.

    Acting: DDIM with ``eta = 0`` over :func:`ddim_timesteps` (``ddim_steps`` of them),
    each step's prediction of the clean action clipped to the box, run with the
    moving average of the network's weights (:attr:`ema_network`). The map from the
    initial noise ``x_T`` to the action is then deterministic, and:

    * deterministically (what evaluation and the DAgger collector use), ``x_T`` is
      drawn once per episode from the policy's own generator (seeded by ``seed``) and
      held, like the latent heads' latent, under ``("policy_state", "latent")``,
      redrawn per environment where ``"is_init"`` is set. The action is a sample of
      the model at every step, so in one of its modes, and a continuous map keeps a
      held noise on its mode as the state moves; the zero latent, the mean of the
      noise, would land between the modes;
    * sampling, a fresh ``x_T`` every step.

    With ``chunk = k > 1`` the head is over the next ``k`` actions at once, flattened
    (``[*B, k * d]``, the step-major layout of ``[*B, k, d]``), as Diffusion Policy
    denoises action sequences: the noise held per episode and the DDIM map are over
    the whole chunk, which :class:`~torchrl_il.policies.ActionChunkPolicy` executes.

    The held noise comes from the head's generator, which keeps advancing from episode
    to episode; :meth:`reseed` restarts it, and evaluation (from the evaluation seed)
    and each round's collection (from the round's seed) call it, so that the same
    weights on the same seeds act the same.

    The moving average (decay ``ema``) is :attr:`ema_network`, a copy of the network
    whose parameters are buffers: the state dict, so every checkpoint, holds it, and
    no optimizer sees it. :meth:`after_optimizer_step` updates it, and
    :class:`~torchrl_il.trainers.BCTrainer` calls that after each optimizer step. Its
    decay warms up as TensorFlow's ``ExponentialMovingAverage(num_updates=...)``,
    ``min(ema, (1 + n) / (10 + n))`` after ``n`` updates, so that a short training run
    does not keep the random initial weights. There is no likelihood: :meth:`log_prob`
    raises.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.
        network: the noise-prediction network, ``[*B, act_dim + obs_dim + 1] -> [*B, act_dim]``
            (a :class:`NoisePredictionNetwork`).

    Keyword Args:
        diffusion_steps: T, the timesteps of the forward process (training).
        ddim_steps: the DDIM steps of acting and sampling, at most ``diffusion_steps``.
        ema: the decay of the weights' moving average, in ``[0, 1)`` (0 acts with the
            trained weights themselves).
        seed: seeds the generator of the noise held per episode.
        chunk: the actions predicted at once (the network's action input and output
            are ``chunk * action_dim`` wide).
        observation_key: the entry read.
        action_key: the entry written.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_diffusion_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=(16,))
        >>> start = TensorDict({"observation": torch.zeros(4, 3), "is_init": torch.ones(4, 1, dtype=torch.bool)}, [4])
        >>> td = policy(start)
        >>> td["action"].shape, td["next", "policy_state", "latent"].shape
        (torch.Size([4, 2]), torch.Size([4, 2]))
        >>> policy.sample(torch.zeros(4, 3), 5).shape
        torch.Size([5, 4, 2])
    """

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        network: nn.Module,
        *,
        diffusion_steps: int = 100,
        ddim_steps: int = 10,
        ema: float = 0.995,
        seed: int = 0,
        chunk: int = 1,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__(observation_spec, action_spec, observation_key=observation_key, action_key=action_key)
        if chunk < 1:
            raise ValueError(f"chunk must be at least 1, got {chunk}")
        self.chunk = chunk
        if chunk > 1:
            # One diffusion over the whole chunk: the bounds repeat step by step.
            self.act_dim *= chunk
            self.register_buffer("center", self.center.repeat(chunk), persistent=False)
            self.register_buffer("half_width", self.half_width.repeat(chunk), persistent=False)
        if diffusion_steps < 1:
            raise ValueError(f"diffusion_steps must be at least 1, got {diffusion_steps}")
        timesteps = ddim_timesteps(diffusion_steps, ddim_steps)
        if not 0 <= ema < 1:
            raise ValueError(f"ema must be in [0, 1), got {ema}")
        self.network = network
        self.ema_network = _frozen_copy(network)
        self.diffusion_steps = diffusion_steps
        self.ddim_steps = ddim_steps
        self.ema = ema
        self.generator = torch.Generator().manual_seed(seed)
        alphas_cumprod = torch.cumprod(1 - cosine_beta_schedule(diffusion_steps).double(), 0)
        # A function of diffusion_steps, so not saved: a state dict cannot disagree with it.
        self.register_buffer("alphas_cumprod", alphas_cumprod.float(), persistent=False)
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        # (t, alpha_bar_t, alpha_bar of the next timestep visited; 1 after the last).
        ends = [alphas_cumprod[t].item() for t in timesteps] + [1.0]
        self._ddim = [(t, ends[k], ends[k + 1]) for k, t in enumerate(timesteps)]
        self.latent_dim = self.act_dim
        self._finish_keys()

    # -- the model, in the unit box on normalized observations -----------------------
    def predict_noise(self, x: torch.Tensor, obs: torch.Tensor, t: torch.Tensor, *, ema: bool = False) -> torch.Tensor:
        """``eps(x_t, o, t)`` for noisy unit actions ``x [*B, d]``, normalized ``obs`` and timesteps ``t [*B]``.

        With ``ema``, the moving average of the weights (what the policy acts with).
        """
        network = self.ema_network if ema else self.network
        obs = obs.expand(*x.shape[:-1], obs.shape[-1])
        return network(torch.cat([x, obs, t.to(x.dtype).unsqueeze(-1).expand(*x.shape[:-1], 1)], -1))

    def denoising_terms(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        timestep: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        pad: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The noise-prediction error and, detached, the error of the clean action it implies.

        Args:
            observation: ``[*B, obs_dim]``, in the task's units.
            action: ``[*B, d]``, in the bounds (``d`` is ``chunk * action_dim``).
            timestep: ``[*B]`` integers in ``[0, diffusion_steps)``; drawn uniformly if ``None``.
            noise: ``[*B, d]``; drawn from ``N(0, I)`` if ``None`` (after the timesteps,
                the order of ``DiffusionBCLoss``'s draws).
            pad: ``[*B, chunk]``, True on the steps of a chunk whose label ran past the
                end of its episode: they add nothing, and both terms are averaged over
                the other steps; ``None``: every step counts.

        Returns:
            Two scalars: ``mean |eps - eps_theta(x_t, o, t)|^2`` over the batch and the
            action dimensions, and the mean absolute error, in the task's units, of the
            clean action predicted from ``x_t`` in one step (clipped to the bounds).
        """
        obs, u = self.normalizer(observation), self.to_unit(action)
        if timestep is None:
            timestep = torch.randint(0, self.diffusion_steps, u.shape[:-1], device=u.device)
        if noise is None:
            noise = torch.randn_like(u)
        alpha_bar = self.alphas_cumprod[timestep].unsqueeze(-1)
        noisy = alpha_bar.sqrt() * u + (1 - alpha_bar).sqrt() * noise
        predicted = self.predict_noise(noisy, obs, timestep)
        with torch.no_grad():
            clean = ((noisy - (1 - alpha_bar).sqrt() * predicted) / alpha_bar.sqrt()).clamp(-1.0, 1.0)
            clean_error = (clean - u).abs() * self.half_width
        error = (predicted - noise).pow(2)
        if pad is None:
            return error.mean(), clean_error.mean()
        return self.masked_mean(error, pad), self.masked_mean(clean_error, pad)

    def masked_mean(self, values: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """The mean of ``values [*B, chunk * action_dim]`` over the steps where ``pad [*B, chunk]`` is False."""
        per_step = values.unflatten(-1, (self.chunk, -1)).mean(-1)
        valid = ~pad
        return torch.where(valid, per_step, torch.zeros((), dtype=per_step.dtype)).sum() / valid.sum()

    def ddim(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """The unit-box action DDIM denoises from ``noise [*N, *B, d]`` at normalized ``obs [*B, obs_dim]``."""
        x = noise
        for t, alpha_bar, alpha_bar_next in self._ddim:
            eps = self.predict_noise(x, obs, torch.full(x.shape[:-1], t, device=x.device), ema=True)
            clean = ((x - math.sqrt(1 - alpha_bar) * eps) / math.sqrt(alpha_bar)).clamp(-1.0, 1.0)
            x = math.sqrt(alpha_bar_next) * clean + math.sqrt(1 - alpha_bar_next) * eps
        return x

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        return self.ddim(obs, torch.randn(num_samples, *obs.shape[:-1], self.act_dim, device=obs.device))

    def _decode_unit(self, obs: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        return self.ddim(obs, latent)

    @torch.no_grad()
    def initial_latent(self, obs: torch.Tensor) -> torch.Tensor:
        """The initial noise an episode holds, ``[*B, d]``, from the policy's generator.

        Drawn on the CPU generator, then moved, so that a seed gives the same noise on
        any device.
        """
        return torch.randn(*obs.shape[:-1], self.act_dim, generator=self.generator).to(obs.device)

    def reseed(self, seed: int) -> None:
        """Restarts the generator of the held noise from ``seed``."""
        self.generator.manual_seed(seed)

    # -- the moving average of the weights -----------------------------------------
    @torch.no_grad()
    def after_optimizer_step(self) -> None:
        """Moves the acting weights toward the trained ones: ``ema <- ema + (1 - decay) (theta - ema)``."""
        n = self.ema_updates
        decay = torch.clamp((1 + n) / (10 + n), max=self.ema).float()
        averaged = dict(self.ema_network.named_buffers())
        names, params = zip(*self.network.named_parameters())
        torch._foreach_lerp_([averaged[name] for name in names], [p.detach() for p in params], 1 - decay)
        n.add_(1)

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, diffusion_steps={self.diffusion_steps}, ddim_steps={self.ddim_steps}, "
                f"ema={self.ema}" + (f", chunk={self.chunk}" if self.chunk > 1 else ""))


def make_diffusion_policy(
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    *,
    num_cells: Sequence[int] = (256, 256),
    activation: Literal["relu", "tanh", "elu", "gelu"] = "relu",
    diffusion_steps: int = 100,
    ddim_steps: int = 10,
    ema: float = 0.995,
    seed: int = 0,
    chunk: int = 1,
    observation_key: str = keys.OBSERVATION,
    action_key: str = keys.ACTION,
) -> DiffusionPolicy:
    """A diffusion head with a :class:`NoisePredictionNetwork` of ``num_cells``.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_cells: hidden layer widths of the noise-prediction network.
        activation: its hidden activation.
        diffusion_steps: T, the timesteps of the forward process.
        ddim_steps: the DDIM steps of acting, at most ``diffusion_steps``.
        ema: the decay of the acting weights' moving average, in ``[0, 1)``.
        seed: seeds the generator of the noise held per episode.
        chunk: the actions predicted at once (see :class:`DiffusionPolicy`).
        observation_key: the entry read.
        action_key: the entry written.

    Returns:
        A :class:`DiffusionPolicy`, trained by :class:`~torchrl_il.objectives.DiffusionLoss`.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded, Unbounded
        >>> policy = make_diffusion_policy(Unbounded(shape=(5,)), Bounded(-1, 1, shape=(2,)), num_cells=(32,),
        ...                                ddim_steps=5)
        >>> policy.act(torch.zeros(4, 5)).shape
        torch.Size([4, 2])
    """
    obs_dim, act_dim = int(observation_spec.shape[-1]), int(action_spec.shape[-1])
    network = NoisePredictionNetwork(obs_dim, chunk * act_dim, num_cells=num_cells, activation=activation)
    return DiffusionPolicy(
        observation_spec,
        action_spec,
        network,
        diffusion_steps=diffusion_steps,
        ddim_steps=ddim_steps,
        ema=ema,
        seed=seed,
        chunk=chunk,
        observation_key=observation_key,
        action_key=action_key,
    )
