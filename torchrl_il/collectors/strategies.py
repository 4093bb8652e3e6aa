"""Labelling strategies: how each interactive algorithm gathers a round's labels.

Each is a :class:`~torchrl_il.collectors.rounds.LabellingStrategy`; the algorithms
(:mod:`torchrl_il.algorithms`) choose one from the config and run the round loop
around it.

* :class:`ExpertDemonstrations`: the expert drives (BC on the interactive budget).
* :class:`BetaMixtureRollouts`: the expert acts with probability beta, labels
  always (DAgger, Ross et al., 2011).
* :class:`NoisyExpertRollouts`: the expert drives with noise on its executed action
  (DART, Laskey et al., 2017).
* :class:`GatedTakeovers`: the learner drives, a gate hands over to the expert, only
  takeovers are labelled (HG-DAgger, Kelly et al., 2019).
* :class:`GatedRollouts`: the learner drives, a gate hands over to the expert, every
  visited state is labelled (EnsembleDAgger, Menda et al., 2019).
* :class:`CorrectiveLabels`: demonstrations plus labels on perturbed physics states
  near them (the side cameras of Bojarski et al., 2016, in simulation).
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict.nn import InteractionType, set_interaction_type

from torchrl_il import keys
from torchrl_il.collectors.chunk_labels import ChunkLabeller, chunk_length
from torchrl_il.collectors.corrective import collect_corrective
from torchrl_il.collectors.gates import Gate
from torchrl_il.collectors.mixture import MixturePolicy
from torchrl_il.collectors.rounds import (
    CORRECTIVE_STREAM,
    HELD_OUT_STREAM,
    MIXTURE_STREAM,
    LabellingStrategy,
    RoundContext,
    RoundData,
)
from torchrl_il.collectors.schedules import BetaSchedule, ConstantBeta
from torchrl_il.data.sources import DEMONSTRATION, ROLLOUT, TAKEOVER, set_source
from torchrl_il.objectives.chunking import chunk_targets

__all__ = [
    "BetaMixtureRollouts",
    "CorrectiveLabels",
    "ExpertDemonstrations",
    "GatedRollouts",
    "GatedTakeovers",
    "NoisyExpertRollouts",
    "count_segments",
]


def _all_labelled(context: RoundContext, data, source: int, info: dict | None = None) -> RoundData:
    """A round in which every visited state was labelled."""
    steps = data.shape[0]
    return RoundData(set_source(data, source), expert_queries=steps, env_steps=steps, episodes=context.episodes,
                     info=info or {})


class BetaMixtureRollouts(LabellingStrategy):
    """The beta-mixture drives; the expert labels every visited state (DAgger).

    The mixture is built once per learner and its ``beta`` set each round from the
    schedule; its generator restarts from the round's seed, so a round draws the
    same coins whether the run was resumed or not. A round with ``beta >= 1`` is
    recorded as demonstrations, any other as rollouts.

    A learner that predicts chunks of ``k`` actions gets, at each visited state, the
    expert's own chunk from it: where the learner may have driven (``beta < 1``), the
    expert is rolled forward ``k - 1`` more steps from the state on a copy of the
    environment (:class:`~torchrl_il.collectors.ChunkLabeller`), and the round's
    expert queries count every expert action so computed; where the expert drove, the
    next ``k`` labels of its episode are that chunk already, one query per state.

    Args:
        schedule: ``schedule(round) -> beta``.
        mode: draw who acts per ``"step"`` or per ``"episode"``.

    Example:
        >>> from torchrl_il.collectors import FirstRoundBeta
        >>> BetaMixtureRollouts(FirstRoundBeta(), mode="episode").mode
        'episode'
    """

    def __init__(self, schedule: BetaSchedule, *, mode: Literal["step", "episode"] = "step") -> None:
        self.schedule = schedule
        self.mode = mode
        self._mixture: MixturePolicy | None = None
        self._labeller: ChunkLabeller | None = None
        self._labeller_of = None

    def _mixture_for(self, context: RoundContext, beta: float) -> MixturePolicy:
        if self._mixture is None or self._mixture.learner is not context.learner:
            self._mixture = context.mixture(beta=beta, mode=self.mode)
        self._mixture.beta = beta
        # The round's stream; collection in rounds gives each environment its own from it.
        self._mixture.generator = torch.Generator().manual_seed(context.seed + MIXTURE_STREAM)
        return self._mixture

    def _labeller_for(self, context: RoundContext, chunk: int) -> ChunkLabeller:
        if self._labeller is None or self._labeller_of is not context.expert or self._labeller.chunk != chunk:
            self._labeller, self._labeller_of = ChunkLabeller(context.expert, chunk), context.expert
        return self._labeller

    def collect(self, context: RoundContext) -> RoundData:
        beta = float(self.schedule(context.index))
        chunk = chunk_length(context.learner)
        mixture = self._mixture_for(context, beta)
        if chunk == 1:
            data = context.rollouts(mixture)
        elif beta >= 1.0:
            # The expert drove: the next labels of its episode are its own chunk.
            data = chunk_targets(context.rollouts(mixture), chunk)
        else:
            data = context.rollouts(mixture, labeller=self._labeller_for(context, chunk))
        expert_fraction = data.get(keys.EXPERT_ACTED).float().mean().item()
        round_data = _all_labelled(context, data, DEMONSTRATION if beta >= 1.0 else ROLLOUT,
                                   {"beta": beta, "expert_acted_fraction": expert_fraction})
        if chunk > 1 and beta < 1.0:
            round_data.expert_queries = ChunkLabeller.expert_actions(data)
        return round_data


class ExpertDemonstrations(BetaMixtureRollouts):
    """The expert drives every round: plain demonstrations, collected round by round (BC).

    Example:
        >>> ExpertDemonstrations().schedule(3)
        1.0
    """

    def __init__(self) -> None:
        super().__init__(ConstantBeta(1.0))


class NoisyExpertRollouts(LabellingStrategy):
    """The noisy expert drives; the stored ``"expert_action"`` is its clean action (DART).

    With ``fit="learner_error"`` the noise is refitted after each round's training to
    the trained learner's error on the noisy expert's distribution, ``Sigma = gain *
    E[(pi(s) - pi*(s))^2]`` (diagonal), as in Laskey et al. (2017), measured on
    ``held_out`` episodes the learner was not trained on: the noisy expert's, on the
    round's held-out seeds (:meth:`RoundContext.held_out`). They are labelled by the
    expert but never stored, so they count as queries and steps, not labels. The
    last round skips them: no round follows to use the noise.

    Args:
        noise_std: the first round's standard deviation per action dimension, in
            action units.
        fit: ``"learner_error"`` refits the noise after every round; ``"fixed"`` keeps it.
        gain: scales the fitted variance.
        held_out: episodes the error is measured on (at least 1).

    Example:
        >>> NoisyExpertRollouts(torch.tensor([0.1]), fit="fixed").state_dict()
        {'noise_std': tensor([0.1000])}
    """

    def __init__(self, noise_std: torch.Tensor, *, fit: Literal["learner_error", "fixed"] = "learner_error",
                 gain: float = 1.0, held_out: int = 1) -> None:
        if fit not in ("learner_error", "fixed"):
            raise ValueError(f"noise fit must be 'learner_error' or 'fixed', got {fit!r}")
        if held_out < 1:
            raise ValueError(f"held_out must be at least 1 episode, got {held_out}")
        self.noise_std = noise_std.float()
        self.fit = fit
        self.gain = gain
        self.held_out = held_out

    def collect(self, context: RoundContext) -> RoundData:
        data = context.rollouts(context.mixture(beta=1.0, expert_noise=self.noise_std))
        return _all_labelled(context, data, DEMONSTRATION, {"noise_std": self.noise_std.mean().item()})

    @torch.no_grad()
    def after_training(self, context: RoundContext, data: RoundData) -> None:
        if self.fit == "fixed" or context.last:
            return
        policy = context.mixture(beta=1.0, expert_noise=self.noise_std)
        policy.generator = torch.Generator().manual_seed(context.seed + HELD_OUT_STREAM)
        held = context.held_out(policy, self.held_out)
        data.expert_queries += held.shape[0]
        data.env_steps += held.shape[0]
        with set_interaction_type(InteractionType.DETERMINISTIC):
            predicted = context.learner(held.select(keys.OBSERVATION).clone()).get(keys.ACTION)
        error = predicted - held.get(keys.EXPERT_ACTION)
        self.noise_std = (self.gain * error.pow(2).mean(0)).sqrt()

    def state_dict(self) -> dict:
        return {"noise_std": self.noise_std}

    def load_state_dict(self, state: dict) -> None:
        self.noise_std = state["noise_std"]


def count_segments(expert_acted: torch.Tensor, episode: torch.Tensor) -> int:
    """Takeover segments: maximal runs of expert steps within one episode.

    Example:
        >>> count_segments(torch.tensor([True, True, False, True]), torch.tensor([0, 0, 0, 0]))
        2
    """
    acted = expert_acted.reshape(-1)
    starts = acted.clone()
    same_episode = episode[1:] == episode[:-1]
    starts[1:] &= ~(acted[:-1] & same_episode)
    return int(starts.sum())


class GatedTakeovers(LabellingStrategy):
    """The learner drives, the gate decides when the expert takes over; takeovers are the labels.

    Round 0 is plain demonstrations: there is no learner to gate yet. Later rounds run
    batches of episodes until ``context.labels`` takeover steps are in, or
    ``max_steps_factor`` times that many environment steps have run.

    Args:
        gate: the takeover rule.
        hold: steps the expert keeps control after the gate last fired.
        ensemble_size: learner heads (the ensemble gate needs more than one).
        max_steps_factor: a round stops after ``factor * labels`` steps even if fewer
            labels came in (a good learner is rarely taken over).

    Example:
        >>> from torchrl_il.collectors import ExpertGate
        >>> GatedTakeovers(ExpertGate(0.1), hold=5).hold
        5
    """

    def __init__(self, gate: Gate, *, hold: int = 10, ensemble_size: int = 1, max_steps_factor: int = 10) -> None:
        self.gate = gate
        self.hold = hold
        self.ensemble_size = ensemble_size
        self.max_steps_factor = max_steps_factor
        self._labels_per_batch: float | None = None  # the last batches' yield: a guess, not state

    def _batches_ahead(self, context: RoundContext, policy, missing: int, steps: int, batch: int) -> int:
        # How many batches to step side by side: as many as the labels still missing
        # would take at the last yield (all it may if the gate has been quiet), within
        # the round's step limit. The round keeps what it would keep one batch at a
        # time, so this guess changes only the speed.
        most = context.side_by_side(policy)
        if most == 1:
            return 1
        batch_steps = context.episodes * context.episode_steps
        left = -(-(self.max_steps_factor * context.labels - steps) // batch_steps)
        if self._labels_per_batch is None:
            guess = 1
        elif self._labels_per_batch == 0:
            guess = most
        else:
            guess = -(-missing // self._labels_per_batch)
        return int(max(1, min(most, left, guess)))

    def collect(self, context: RoundContext) -> RoundData:
        if context.index == 0:
            return _all_labelled(context, context.rollouts(context.mixture(beta=1.0)), DEMONSTRATION)
        wanted = context.labels
        policy = context.mixture(gate=self.gate, hold=self.hold)
        kept, labels, steps, takeovers, episodes, batch = [], 0, 0, 0, 0, 0
        ahead: list = []  # batches collected side by side, not yet looked at
        while labels < wanted and steps < self.max_steps_factor * wanted:
            if not ahead:
                count = self._batches_ahead(context, policy, wanted - labels, steps, batch)
                ahead = context.rollout_batches(policy, batch, count)
            data = ahead.pop(0)
            acted = data.get(keys.EXPERT_ACTED).reshape(-1)
            episode = data.get(keys.EPISODE) + episodes
            data.set(keys.EPISODE, episode)
            takeovers += count_segments(acted, episode)
            steps += data.shape[0]
            episodes += context.episodes
            kept.append(data[acted])
            labels += int(acted.sum())
            batch += 1
            self._labels_per_batch = labels / batch
        data = set_source(torch.cat(kept), TAKEOVER)  # possibly empty: the gate never fired
        queries = steps if self.gate.needs_expert else labels
        return RoundData(data, expert_queries=queries, env_steps=steps, episodes=episodes,
                         takeovers=takeovers, info={"takeover_fraction": labels / max(steps, 1)})


class GatedRollouts(LabellingStrategy):
    """The learner drives, the gate decides when the expert takes over; every visited state is labelled.

    EnsembleDAgger's collection (Menda et al., 2019): who acts is the gate's call, as in
    :class:`GatedTakeovers`, and the data are aggregated as DAgger's are, each round's
    ``labels_per_round`` steps all labelled by the expert. Round 0 is plain
    demonstrations: there is no learner to gate yet.

    Args:
        gate: the takeover rule (:class:`~torchrl_il.collectors.EnsembleDAggerGate`).
        hold: steps the expert keeps control after the gate last fired.
        ensemble_size: learner heads (a gate that reads the spread needs more than one).

    Example:
        >>> from torchrl_il.collectors import EnsembleDAggerGate
        >>> GatedRollouts(EnsembleDAggerGate(), ensemble_size=5).ensemble_size
        5
    """

    def __init__(self, gate: Gate, *, hold: int = 0, ensemble_size: int = 1) -> None:
        self.gate = gate
        self.hold = hold
        self.ensemble_size = ensemble_size

    def collect(self, context: RoundContext) -> RoundData:
        if context.index == 0:
            return _all_labelled(context, context.rollouts(context.mixture(beta=1.0)), DEMONSTRATION)
        data = context.rollouts(context.mixture(gate=self.gate, hold=self.hold))
        acted = data.get(keys.EXPERT_ACTED).reshape(-1)
        steps = data.shape[0]
        return RoundData(set_source(data, ROLLOUT), expert_queries=steps, env_steps=steps,
                         episodes=context.episodes, takeovers=count_segments(acted, data.get(keys.EPISODE)),
                         info={"expert_acted_fraction": acted.float().mean().item()})


class CorrectiveLabels(LabellingStrategy):
    """Demonstrations plus ``fraction`` of the round's labels on perturbed states near them.

    The learner never runs: see :func:`~torchrl_il.collectors.collect_corrective`.

    Args:
        fraction: the share of a round's labels that are corrective, in [0, 1).
        position_scale: standard deviation of the joint position perturbation.
        velocity_scale: standard deviation of the joint velocity perturbation.

    Example:
        >>> CorrectiveLabels(fraction=0.25).fraction
        0.25
    """

    #: What a corrective round keeps of its transitions: labels on single states.
    KEPT = (keys.OBSERVATION, keys.EXPERT_ACTION, keys.EPISODE, keys.SOURCE)

    def __init__(self, *, fraction: float = 0.5, position_scale: float = 0.1, velocity_scale: float = 0.5) -> None:
        if not 0 <= fraction < 1:
            raise ValueError(f"corrective_fraction must be in [0, 1), got {fraction}")
        self.fraction = fraction
        self.position_scale = position_scale
        self.velocity_scale = velocity_scale

    def collect(self, context: RoundContext) -> RoundData:
        total, steps = context.labels, context.episode_steps
        episodes = max(1, round((1 - self.fraction) * total / steps))
        demos, corrective = collect_corrective(
            context.task, context.expert, episodes, seed=context.seed, episode_steps=steps,
            num_labels=max(0, total - episodes * steps), position_scale=self.position_scale,
            velocity_scale=self.velocity_scale, generator_seed=context.seed + CORRECTIVE_STREAM,
            num_envs=context.num_envs,
        )
        data = torch.cat([demos.select(*self.KEPT), corrective.select(*self.KEPT)])
        return RoundData(data, expert_queries=data.shape[0], env_steps=demos.shape[0], episodes=episodes,
                         info={"corrective_labels": corrective.shape[0]})
