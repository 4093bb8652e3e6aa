"""The interface of the policy heads that can represent several modes.

A multimodal head is a full distribution over actions given the observation. It
exposes the distribution through tensors (:meth:`MultimodalPolicy.log_prob`,
:meth:`MultimodalPolicy.sample`), which is what its loss module and the
correctness tests use, and acts through the TensorDict interface like every
policy of the library: it reads ``"observation"`` and writes ``"action"``.

How it acts depends on the interaction type (``tensordict.nn.set_interaction_type``):

* deterministic (the default, what evaluation and the DAgger collector use): an
  acting rule that *commits to one mode*. Acting with the mean of a multimodal
  distribution, or decoding z = 0, lands between the modes, which is the failure
  these heads exist to fix. Each head chooses its rule (:meth:`_act_unit`): the
  most probable component's mean, the best of N samples by log-likelihood, or a
  latent drawn once per episode (:meth:`MultimodalPolicy.initial_latent`) and held
  until the environment resets.
* random: plain sampling, a fresh draw every step (for latent heads, a fresh
  latent every step, which averages the modes out through the dynamics).

Subclasses work in the unit box ``[-1, 1]^d`` (the action rescaled by the bounds) on
the normalized observation; the base class maps to and from the task's units,
including the log-determinant of that affine map in :meth:`log_prob`.

A head whose deterministic rule holds a latent per episode sets ``latent_dim`` and
implements :meth:`_sample_latent` and :meth:`_decode_unit`; its latent is a
TensorDict entry under ``("policy_state", "latent")``, registered by
:meth:`make_primer`, redrawn wherever ``"is_init"`` is set and carried from step to
step by TorchRL like a recurrent state (the collectors drop it before transitions
enter a dataset).
"""

from __future__ import annotations


import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase
from tensordict.nn.probabilistic import interaction_type
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_il import keys
from torchrl_il.envs.registry import action_bounds
from torchrl_il.policies.networks import InputNormalizer

__all__ = ["LATENT", "POLICY_STATE", "MultimodalPolicy", "best_of"]

POLICY_STATE = "policy_state"
#: Where a latent head keeps the latent it acts with during an episode.
LATENT = (POLICY_STATE, "latent")

_DETERMINISTIC = (None, InteractionType.DETERMINISTIC, InteractionType.MODE, InteractionType.MEAN)


def best_of(candidates: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
    """The candidate with the highest score, per batch element.

    Args:
        candidates: ``[N, *B, k]``.
        scores: ``[N, *B]``.

    Returns:
        ``[*B, k]``.
    """
    index = scores.argmax(0)[None, ..., None].expand(1, *candidates.shape[1:])
    return candidates.gather(0, index).squeeze(0)


class MultimodalPolicy(TensorDictModuleBase):
    """Base class of the multimodal policy heads.

    Args:
        observation_spec: spec of the flat observation (its last dim is the input size).
        action_spec: the bounded action spec.

    Keyword Args:
        num_action_samples: N of the best-of-N acting rule (heads that use it).
        observation_key: the entry read.
        action_key: the entry written.

    Subclasses implement :meth:`_log_prob_unit` (or, for heads without an exact
    likelihood, :meth:`log_prob` raises) and :meth:`_sample_unit`, and may override
    :meth:`_act_unit`. The training options of a head (a KL weight, a kernel bandwidth,
    a label smoothing) belong to its loss module in :mod:`torchrl_il.objectives`.
    """

    #: Size of the per-episode latent of the deterministic rule; 0: no latent.
    latent_dim: int = 0
    #: Seed of the fixed noise that the best-of-N acting rule draws from.
    act_seed: int = 0
    #: Latent heads: prior draws that :meth:`initial_latent` chooses among, and the
    #: prior draws of its marginal-likelihood estimate.
    num_latent_candidates: int = 16
    num_marginal_samples: int = 64

    def __init__(
        self,
        observation_spec: TensorSpec,
        action_spec: TensorSpec,
        *,
        num_action_samples: int = 32,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.ACTION,
    ) -> None:
        super().__init__()
        if num_action_samples < 1:
            raise ValueError(f"num_action_samples must be at least 1, got {num_action_samples}")
        self.obs_dim = int(observation_spec.shape[-1])
        self.act_dim = int(action_spec.shape[-1])
        self.spec = action_spec
        self.num_action_samples = num_action_samples
        self.observation_key = observation_key
        self.action_key = action_key
        self.normalizer = InputNormalizer(self.obs_dim)
        low, high = action_bounds(action_spec)
        self.register_buffer("center", ((high + low) / 2).float(), persistent=False)
        self.register_buffer("half_width", ((high - low) / 2).float(), persistent=False)
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def _finish_keys(self) -> None:
        """Called by latent heads once ``latent_dim`` is set: adds the state entries."""
        if self.latent_dim:
            self.in_keys = [self.observation_key, keys.IS_INIT, LATENT]
            self.out_keys = [self.action_key, (keys.NEXT, *LATENT)]

    # -- to implement, in the unit box on normalized observations --------------------
    def _log_prob_unit(self, obs: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``log p(u | o)`` of unit-box actions ``u [*B, d]`` given ``obs [*B, obs_dim]``."""
        raise NotImplementedError(f"{type(self).__name__} has no exact log-likelihood")

    def _sample_unit(self, obs: torch.Tensor, num_samples: int) -> torch.Tensor:
        """``num_samples`` draws per observation, ``[num_samples, *B, d]``."""
        raise NotImplementedError

    def _act_unit(self, obs: torch.Tensor, latent: torch.Tensor | None) -> torch.Tensor:
        """The committed deterministic action; by default the best of N samples."""
        if self.latent_dim:
            return self._decode_unit(obs, latent)
        samples = self._sample_unit(obs, self.num_action_samples)  # [N, *B, d]
        return best_of(samples, self._log_prob_unit(obs.expand(samples.shape[0], *obs.shape), samples))

    def _sample_latent(self, batch: torch.Size) -> torch.Tensor:
        """A latent per batch element, ``[*batch, latent_dim]`` (latent heads only)."""
        return torch.randn(*batch, self.latent_dim)

    def _decoder_log_prob(self, obs: torch.Tensor, latent: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``log p(u | o, z)`` (latent heads only), broadcasting over leading dimensions."""
        raise NotImplementedError

    @torch.no_grad()
    def initial_latent(self, obs: torch.Tensor) -> torch.Tensor:
        """The latent an episode holds, drawn at its first step; ``[*B, latent_dim]``.

        The best of ``num_latent_candidates`` prior draws: the one whose decoded
        action at the episode's first observation is the most probable under the
        policy's own marginal ``p(a | o) = E_{z ~ N(0, I)} p(a | o, z)`` (estimated
        with ``num_marginal_samples`` prior draws). A continuous decoder maps the
        region of the prior between two modes' latents to actions between the
        modes; those actions have little marginal density, so the rule commits to
        a mode. With one candidate it is a plain prior draw.
        """
        batch = obs.shape[:-1]
        n = self.num_latent_candidates
        if n <= 1:
            return self._sample_latent(batch)
        candidates = torch.randn(n, *batch, self.latent_dim)
        actions = self._decode_unit(obs, candidates)  # [N, *B, d]
        prior = torch.randn(self.num_marginal_samples, 1, *batch, self.latent_dim)
        log_p = self._decoder_log_prob(obs, prior, actions.unsqueeze(0))  # [M, N, *B]
        return best_of(candidates, log_p.logsumexp(0))

    def _decode_unit(self, obs: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """The action the decoder gives with the latent held fixed (latent heads only)."""
        raise NotImplementedError

    # -- the public tensor interface, in the task's units ----------------------------
    def to_unit(self, action: torch.Tensor) -> torch.Tensor:
        """Maps actions in the bounds onto ``[-1, 1]``."""
        return (action - self.center) / self.half_width

    def from_unit(self, u: torch.Tensor) -> torch.Tensor:
        """Maps ``[-1, 1]`` onto the bounds."""
        return self.center + self.half_width * u

    def log_prob(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``log p(a | o)``, vectorized over the leading dimensions; ``[*B]``."""
        log_det = self.half_width.log().sum()
        return self._log_prob_unit(self.normalizer(observation), self.to_unit(action)) - log_det

    def sample(self, observation: torch.Tensor, num_samples: int | None = None) -> torch.Tensor:
        """Actions drawn from ``p(a | o)``: ``[*B, d]``, or ``[num_samples, *B, d]``."""
        n = 1 if num_samples is None else num_samples
        u = self._sample_unit(self.normalizer(observation), n)
        u = self.from_unit(u)
        return u.squeeze(0) if num_samples is None else u

    def act(self, observation: torch.Tensor, latent: torch.Tensor | None = None) -> torch.Tensor:
        """The committed deterministic action (a latent head needs its held ``latent``).

        Heads that act by the best of N samples draw them from the same fixed noise
        at every call (common random numbers, seeded by ``act_seed``), so the
        deterministic action is a function of the observation: the same state
        gives the same action, as for every other policy of the library, and the
        global random stream is left untouched.
        """
        obs = self.normalizer(observation)
        if self.latent_dim and latent is None:
            latent = self.initial_latent(obs)
        return self._act(obs, latent)

    def _act(self, obs: torch.Tensor, latent: torch.Tensor | None) -> torch.Tensor:
        """:meth:`act` on a normalized observation, in the task's units."""
        if self.latent_dim:
            return self.from_unit(self._act_unit(obs, latent))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.act_seed)
            return self.from_unit(self._act_unit(obs, None))

    # -- TensorDict interface ---------------------------------------------------------
    def make_primer(self) -> TensorDictPrimer | None:
        """The transform that adds the latent entry to an environment (latent heads)."""
        if not self.latent_dim:
            return None
        spec = Composite({POLICY_STATE: Composite({"latent": Unbounded(shape=(self.latent_dim,))})})
        return TensorDictPrimer(spec, expand_specs=True)

    def _held_latent(self, tensordict: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
        batch = obs.shape[:-1]
        latent = tensordict.get(LATENT, None)
        if latent is None:
            return self.initial_latent(obs)
        is_init = tensordict.get(keys.IS_INIT, None)
        if is_init is None or not bool(is_init.any()):
            return latent
        return torch.where(is_init.reshape(*batch, 1), self.initial_latent(obs), latent)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.observation_key)
        obs = self.normalizer(observation)
        latent = None
        if self.latent_dim:
            latent = self._held_latent(tensordict, obs)
            tensordict.set((keys.NEXT, *LATENT), latent)
        if interaction_type() in _DETERMINISTIC:
            action = self._act(obs, latent)
        else:
            action = self.from_unit(self._sample_unit(obs, 1).squeeze(0))
        tensordict.set(self.action_key, torch.clamp(action, self.center - self.half_width,
                                                    self.center + self.half_width))
        return tensordict

    def extra_repr(self) -> str:
        return f"obs_dim={self.obs_dim}, act_dim={self.act_dim}"
