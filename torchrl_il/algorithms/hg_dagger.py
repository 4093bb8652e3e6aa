"""``algo=hg_dagger``: expert-gated DAgger (HG-DAgger, Kelly et al., 2019).

The learner drives; a gate hands control to the expert while the learner goes
wrong, and only those takeover segments are labelled, so the labels are the
expert's own coherent corrections rather than its opinion on states it would not
have reached. ``gate: expert`` is the expert's judgement (it watches every step);
``gate: ensemble`` is the learner's own uncertainty, the spread of an ensemble of
heads (EnsembleDAgger, Menda et al., 2019), which needs the expert only once it fires.
Round 0 is plain demonstrations: there is no learner to gate yet.
"""

from __future__ import annotations

import torch

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.interactive import InteractiveRun, RoundCollector, RoundData, run_interactive
from torchrl_il.collectors import GATES, Gate
from torchrl_il.data.sources import DEMONSTRATION, TAKEOVER

__all__ = ["GatedCollector", "run_hg_dagger"]


def count_segments(expert_acted: torch.Tensor, episode: torch.Tensor) -> int:
    """Takeover segments: maximal runs of expert steps within one episode."""
    acted = expert_acted.reshape(-1)
    starts = acted.clone()
    same_episode = episode[1:] == episode[:-1]
    starts[1:] &= ~(acted[:-1] & same_episode)
    return int(starts.sum())


class GatedCollector(RoundCollector):
    """The learner drives, the gate decides when the expert takes over.

    Args:
        gate: the takeover rule.
        hold: steps the expert keeps control after the gate last fired.
        ensemble_size: learner heads (the ensemble gate needs more than one).
        max_steps_factor: a round stops after ``factor * labels_per_round`` steps
            even if fewer labels came in (a good learner is rarely taken over).
    """

    def __init__(self, gate: Gate, *, hold: int = 10, ensemble_size: int = 1, max_steps_factor: int = 10) -> None:
        self.gate = gate
        self.hold = hold
        self.ensemble_size = ensemble_size
        self.max_steps_factor = max_steps_factor

    def collect(self, run: InteractiveRun, round_index: int) -> RoundData:
        if round_index == 0:
            data = run.rollouts(run.mixture(round_index, beta=1.0), round_index)
            data.set(keys.SOURCE, torch.full((data.shape[0],), DEMONSTRATION, dtype=torch.long))
            steps = data.shape[0]
            return RoundData(data, expert_queries=steps, env_steps=steps, episodes=run.episodes_per_round)
        wanted = run.algo.labels_per_round
        policy = run.mixture(round_index, gate=self.gate, hold=self.hold)
        kept, labels, steps, takeovers, episodes, batch = [], 0, 0, 0, 0, 0
        while labels < wanted and steps < self.max_steps_factor * wanted:
            data = run.rollouts(policy, round_index, batch)
            acted = data.get(keys.EXPERT_ACTED).reshape(-1)
            episode = data.get(keys.EPISODE) + episodes
            data.set(keys.EPISODE, episode)
            takeovers += count_segments(acted, episode)
            steps += data.shape[0]
            episodes += run.episodes_per_round
            kept.append(data[acted])
            labels += int(acted.sum())
            batch += 1
        data = torch.cat(kept)  # possibly empty: the gate never fired
        data.set(keys.SOURCE, torch.full((data.shape[0],), TAKEOVER, dtype=torch.long))
        queries = steps if self.gate.needs_expert else labels
        return RoundData(data, expert_queries=queries, env_steps=steps, episodes=episodes,
                         takeovers=takeovers, info={"takeover_fraction": labels / max(steps, 1)})


def run_hg_dagger(ctx: RunContext) -> dict:
    """Expert-gated DAgger with ``algo.gate`` (``expert`` or ``ensemble``)."""
    algo = ctx.cfg.algo
    if algo.gate not in GATES:
        raise ValueError(f"unknown gate {algo.gate!r}; valid gates: {', '.join(GATES)}")
    ensemble = algo.ensemble_size if algo.gate == "ensemble" else 1
    collector = GatedCollector(GATES[algo.gate](algo.threshold), hold=algo.hold, ensemble_size=ensemble,
                               max_steps_factor=algo.max_steps_factor)
    return run_interactive(ctx, collector)
