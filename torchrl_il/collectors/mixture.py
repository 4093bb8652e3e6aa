"""The mixture of expert and learner that interactive imitation collects with.

DAgger (Ross et al., 2011) runs ``pi_i = beta_i * pi* + (1 - beta_i) * pi_hat_i``:
in each environment, at each step (or for each whole episode), the expert's action
is executed with probability ``beta`` and the learner's otherwise, and the expert
labels every visited state. DART (Laskey et al., 2017) is the ``beta = 1`` case with
noise on the executed expert action; expert-gated DAgger lets a gate decide instead
of a coin (see :mod:`torchrl_il.collectors.gates`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, set_interaction_type
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, TensorDictPrimer
from torchrl.modules.utils import get_primers_from_module

from torchrl_il import keys
from torchrl_il.collectors.gates import Gate
from torchrl_il.envs.registry import action_bounds
from torchrl_il.policies.mode_function import deterministic_action_fn
from torchrl_il.policies.seeding import reseed_hooks

__all__ = ["MIXTURE_STATE", "MixturePolicy", "add_primers", "environment_generators"]

#: Where the mixture keeps what it remembers across steps of an episode.
MIXTURE_STATE = "mixture"
_EXPERT_IN_CONTROL = (MIXTURE_STATE, "expert_in_control")
_HOLD = (MIXTURE_STATE, "hold")


def _primers_of(module) -> list[TensorDictPrimer]:
    make = getattr(module, "make_primer", None)
    if make is not None:
        primer = make()
    elif any(hasattr(m, "make_tensordict_primer") for m in module.modules()):
        # TorchRL's recurrent modules (LSTMModule, GRUModule), also inside a sequence.
        primer = get_primers_from_module(module)
    else:
        primer = None
    if primer is None:
        return []
    return list(primer) if isinstance(primer, (list, tuple)) else [primer]


def environment_generators(seed: int, first: int, count: int) -> list[torch.Generator]:
    """One generator per environment: environment ``g`` (its global index) gets one seeded from ``(seed, g)``.

    The seed mixes both numbers (numpy's ``SeedSequence``), so neighbouring seeds or
    indices give unrelated streams. Environments ``first .. first + count - 1`` get
    theirs: a collection worker builds only its own, and what environment ``g`` draws
    is the same however many processes share the environments.

    Example:
        >>> a = environment_generators(3, 0, 4)
        >>> b = environment_generators(3, 2, 2)
        >>> torch.equal(torch.rand(2, generator=a[2]), torch.rand(2, generator=b[0]))
        True
    """
    if first < 0 or count < 0:
        raise ValueError(f"first and count must be non-negative, got first={first}, count={count}")
    return [torch.Generator().manual_seed(int(np.random.SeedSequence([seed, g]).generate_state(1, np.uint64)[0]))
            for g in range(first, first + count)]


def add_primers(env: EnvBase, *modules) -> EnvBase:
    """Adds each module's state entries (expert, mixture or recurrent learner) to ``env``."""
    for module in modules:
        for primer in _primers_of(module):
            env = env.append_transform(primer)
    return env


class MixturePolicy(TensorDictModuleBase):
    """Executes the expert's or the learner's action, per environment; records both.

    Every step writes ``"expert_action"`` (the label, always computed),
    ``"learner_action"``, the executed ``"action"`` and a boolean ``"expert_acted"``.
    The learner steps on every observation, also when the expert acts, so that a
    recurrent learner's hidden state follows the whole trajectory; a stateful
    expert likewise keeps its own state per environment. A learner that executes
    action chunks (:class:`~torchrl_il.policies.ActionChunkPolicy`) has its stored
    chunk marked stale wherever the expert acted, so it plans afresh at its next step.

    Who acts:

    * no ``gate``: the expert with probability ``beta``, drawn per environment at each
      step (``mode="step"``) or once per episode at its first step (``mode="episode"``);
    * a ``gate``: the learner, except while the gate fires, and for ``hold`` steps
      after it last fired (so that takeover segments are coherent).

    Args:
        expert: writes ``"expert_action"``.
        learner: writes ``"action"`` (an ensemble also writes ``"action_spread"``).

    Keyword Args:
        action_spec: the task's bounded action spec; executed actions are clipped to it.
        beta: the probability that the expert acts; change it between rounds with
            :attr:`beta`.
        mode: draw who acts per ``"step"`` or per ``"episode"``.
        gate: expert-gated control instead of the coin.
        hold: with a gate, steps the expert keeps control after the gate last fired.
        expert_noise: standard deviation of Gaussian noise added to the executed
            expert action (DART), a scalar or one per action dimension, in action
            units; the stored ``"expert_action"`` stays clean.
        learner_interaction: the learner acts with its mode (``"deterministic"``) or
            samples (``"random"``).
        generator: random numbers for the coin and the noise; ``None`` uses torch's
            global generator. A list of generators gives each environment of the batch
            its own (row ``i`` draws from ``generator[i]``; see :func:`environment_generators`
            and :meth:`seed_environments`), so that what an environment draws does not
            depend on the others beside it.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> from torchrl_il.policies import make_policy
        >>> env = make_env("cartpole_swingup", num_envs=4)
        >>> expert = make_expert("cartpole_swingup", action_spec=env.action_spec)
        >>> learner = make_policy("gaussian", env.observation_spec["observation"], env.action_spec)
        >>> mix = MixturePolicy(expert, learner, action_spec=env.action_spec, beta=0.5)
        >>> td = env.rollout(5, mix)
        >>> sorted(k for k in ("action", "expert_action", "learner_action", "expert_acted") if k in td.keys())
        ['action', 'expert_acted', 'expert_action', 'learner_action']
    """

    def __init__(
        self,
        expert: TensorDictModuleBase,
        learner: TensorDictModuleBase,
        *,
        action_spec,
        beta: float = 0.0,
        mode: Literal["step", "episode"] = "step",
        gate: Gate | None = None,
        hold: int = 0,
        expert_noise: float | torch.Tensor = 0.0,
        learner_interaction: Literal["deterministic", "random"] = "deterministic",
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
    ) -> None:
        super().__init__()
        if mode not in ("step", "episode"):
            raise ValueError(f"mode must be 'step' or 'episode', got {mode!r}")
        if learner_interaction not in ("deterministic", "random"):
            raise ValueError(
                f"learner_interaction must be 'deterministic' or 'random', got {learner_interaction!r}"
            )
        if hold < 0:
            raise ValueError(f"hold must be non-negative, got {hold}")
        self.expert = expert
        self.learner = learner
        self.beta = beta
        self.mode = mode
        self.gate = gate
        self.hold = hold
        self.generator = generator
        self._interaction = (
            InteractionType.DETERMINISTIC if learner_interaction == "deterministic" else InteractionType.RANDOM
        )
        # The learner's mode as a plain function of the observation, where the policy
        # allows it (see torchrl_il.policies.mode_function); the same action, less overhead.
        self._direct = deterministic_action_fn(learner) if learner_interaction == "deterministic" else None
        low, high = action_bounds(action_spec)
        self.register_buffer("low", low, persistent=False)
        self.register_buffer("high", high, persistent=False)
        self.register_buffer("expert_noise", torch.as_tensor(expert_noise, dtype=torch.float32).clone(),
                             persistent=False)
        # A learner that executes action chunks plans afresh after a step someone else acted on.
        self._replan_where = [module.replan_where for module in learner.modules()
                              if callable(getattr(module, "replan_where", None))]
        learner_in = [k for k in learner.in_keys if k not in (keys.ACTION,)]
        self.in_keys = list(dict.fromkeys([*expert.in_keys, *learner_in, keys.IS_INIT, *self._state_keys()]))
        learner_out = [k for k in learner.out_keys if k != keys.ACTION]
        self.out_keys = list(
            dict.fromkeys(
                [keys.ACTION, keys.EXPERT_ACTION, keys.LEARNER_ACTION, keys.EXPERT_ACTED,
                 *[k for k in expert.out_keys if k != keys.EXPERT_ACTION], *learner_out,
                 *[(keys.NEXT, *k) for k in self._state_keys()]]
            )
        )

    def __getstate__(self) -> dict:
        # The learner's mode function is a closure: a worker process rebuilds it (a
        # DistributedCollector's mp launcher pickles the policy factory as it stands).
        state = self.__dict__.copy()
        state["_direct"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self._interaction == InteractionType.DETERMINISTIC:
            self._direct = deterministic_action_fn(self.learner)

    @property
    def draws_random(self) -> bool:
        """Whether a step draws random numbers (the coin, DART's noise, a sampling learner, or a
        learner with a generator of its own, as the diffusion head's held noise)."""
        return (self.gate is None or bool((self.expert_noise > 0).any())
                or self._interaction != InteractionType.DETERMINISTIC or bool(reseed_hooks(self.learner)))

    def _state_keys(self) -> list[tuple[str, str]]:
        if self.gate is not None:
            return [_HOLD]
        return [_EXPERT_IN_CONTROL] if self.mode == "episode" else []

    def make_primer(self) -> list[TensorDictPrimer]:
        """The transforms that add the expert's, the learner's and the mixture's state."""
        primers = _primers_of(self.expert) + _primers_of(self.learner)
        if self._state_keys():
            spec = {_EXPERT_IN_CONTROL: Unbounded(shape=(1,), dtype=torch.bool)} if self.gate is None else {
                _HOLD: Unbounded(shape=(1,), dtype=torch.int64)}
            primers.append(TensorDictPrimer(Composite(spec), expand_specs=True))
        return primers

    def seed_environments(self, seed: int, first: int, count: int) -> None:
        """Gives environments ``first .. first + count - 1`` (the rows of the batches this
        copy steps) generators keyed on their global index (:func:`environment_generators`)."""
        self.generator = environment_generators(seed, first, count)

    def _draw(self, sample, shape: torch.Size) -> torch.Tensor:
        """``sample(shape)`` from the generator, or row by row from each environment's own."""
        generator = self.generator
        if generator is None or isinstance(generator, torch.Generator):
            return sample(shape, generator=generator)
        shape = torch.Size(shape)
        rows = shape[:-1].numel()
        if rows != len(generator):
            raise ValueError(f"the mixture has {len(generator)} environment generators for a batch of {rows} "
                             "environments; seed_environments with the batch's size")
        return torch.stack([sample(shape[-1:], generator=g) for g in generator]).reshape(shape)

    def _uniform(self, shape: torch.Size) -> torch.Tensor:
        return self._draw(torch.rand, shape)

    def _state(self, tensordict: TensorDictBase, key, batch, dtype, is_init) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            return torch.zeros(*batch, 1, dtype=dtype)
        return torch.where(is_init, torch.zeros((), dtype=dtype), value)

    def _act_learner(self, tensordict: TensorDictBase) -> torch.Tensor:
        if self._direct is not None:
            in_key, mode = self._direct
            return mode(tensordict.get(in_key))
        with set_interaction_type(self._interaction):
            self.learner(tensordict)
        return tensordict.get(keys.ACTION)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        learner_action = self._act_learner(tensordict)
        tensordict.set(keys.LEARNER_ACTION, learner_action)
        self.expert(tensordict)
        expert_action = tensordict.get(keys.EXPERT_ACTION)
        batch = expert_action.shape[:-1]
        is_init = tensordict.get(keys.IS_INIT, None)
        if is_init is None:
            is_init = torch.ones(*batch, 1, dtype=torch.bool)
        if self.gate is not None:
            hold = self._state(tensordict, _HOLD, batch, torch.int64, is_init)
            fires = self.gate(tensordict, self.low, self.high)
            expert_acts = fires | (hold > 0)
            next_hold = torch.where(fires, torch.full_like(hold, self.hold), (hold - 1).clamp_min(0))
            tensordict.set((keys.NEXT, *_HOLD), next_hold)
        elif self.mode == "episode":
            carried = self._state(tensordict, _EXPERT_IN_CONTROL, batch, torch.bool, torch.zeros_like(is_init))
            drawn = self._uniform(carried.shape) < self.beta
            expert_acts = torch.where(is_init, drawn, carried)
            tensordict.set((keys.NEXT, *_EXPERT_IN_CONTROL), expert_acts)
        else:
            expert_acts = self._uniform((*batch, 1)) < self.beta
        executed_expert = expert_action
        if bool((self.expert_noise > 0).any()):
            noise = self._draw(torch.randn, expert_action.shape) * self.expert_noise
            executed_expert = torch.clamp(expert_action + noise, self.low, self.high)
        action = torch.where(expert_acts, executed_expert, learner_action)
        tensordict.set(keys.ACTION, action)
        tensordict.set(keys.EXPERT_ACTED, expert_acts)
        for replan_where in self._replan_where:
            replan_where(tensordict, expert_acts)
        return tensordict

