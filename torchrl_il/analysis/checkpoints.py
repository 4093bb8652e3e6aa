"""The compounding-error study on dm-control: BC and DAgger checkpoints at matched eps.

For each run of an interactive multirun (every round's policy saved under
``interactive/policies``), the held-out mistake rate ``eps`` of each round's policy
is measured on expert states it was never trained on, with the same cost as
everywhere (:func:`torchrl_il.evaluation.disagreement`). BC and DAgger checkpoints
of the same task and seed whose ``eps`` lie within a tolerance of each other are
paired, and each is rolled out on its own for the per-step cost along its
trajectories, the survival curve and the drift of its states from the expert's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, set_interaction_type

from torchrl_il import keys
from torchrl_il.config import read_run_config
from torchrl_il.policies.backbones import policy_from_config
from torchrl_il.envs import action_bounds, make_env
from torchrl_il.evaluation import disagreement
from torchrl_il.io import CheckpointError, load_torch_file

__all__ = ["Checkpoint", "held_out_eps", "load_checkpoints", "load_policy_weights", "match_by_eps", "state_drift"]


def load_policy_weights(policy, path: Path, state: dict, *, what: str) -> None:
    """Loads a state dict read from ``path`` into ``policy``; one line when it is not this policy's.

    Raises:
        CheckpointError: ``state`` is not a state dict of tensors matching the policy.
    """
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{what} {path} holds no policy state dict (a mapping of names to tensors)")
    try:
        policy.load_state_dict(state)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0]
        raise CheckpointError(f"{what} {path} does not match the run's policy: {first}") from None


@dataclass
class Checkpoint:
    """One round's policy of one run."""

    task: str
    algo: str
    seed: int
    round: int
    labels: int
    path: Path
    cfg: dict
    eps: float = math.nan
    extra: dict = field(default_factory=dict)

    def policy(self):
        cfg = OmegaConf.create(self.cfg)
        env = make_env(self.task)
        policy = policy_from_config(cfg, env.observation_spec[keys.OBSERVATION], env.action_spec)
        env.close()
        load_policy_weights(policy, self.path, load_torch_file(self.path, what="round policy"), what="round policy")
        return policy.eval()


def load_checkpoints(multirun_dir: str | Path, algos: tuple[str, ...] = ("bc", "dagger")) -> list[Checkpoint]:
    """Every saved round policy of the completed runs of ``algos`` below ``multirun_dir``.

    Each run's config is checked as it is read (:func:`torchrl_il.config.read_run_config`),
    and round policies are read as weights only, when :meth:`Checkpoint.policy` is called.

    Raises:
        FileNotFoundError: no round policy below ``multirun_dir``.
        ConfigError: a run's config names a refused ``_target_``.
    """
    out = []
    for results_file in sorted(Path(multirun_dir).rglob("results.json")):
        run_dir = results_file.parent
        res = json.loads(results_file.read_text())
        if res["algo"] not in algos or "rounds" not in res:
            continue
        cfg = OmegaConf.to_container(read_run_config(run_dir), resolve=True)
        for record in res["rounds"]:
            path = run_dir / "interactive" / "policies" / f"round_{record['round']:03d}.pt"
            if path.is_file():
                out.append(Checkpoint(res["task"], res["algo"], res["seed"], record["round"],
                                      record["data"]["expert_labels"], path, cfg))
    if not out:
        raise FileNotFoundError(f"no saved round policies of {', '.join(algos)} below {multirun_dir}")
    return out


@torch.no_grad()
def held_out_eps(policy, states: TensorDictBase, action_spec, tolerance: float = 0.1) -> float:
    """The fraction of held-out expert states where the policy's mode is a mistake."""
    with set_interaction_type(InteractionType.DETERMINISTIC):
        action = policy(states.select(keys.OBSERVATION).clone()).get(keys.ACTION)
    low, high = action_bounds(action_spec)
    return disagreement(action, states.get(keys.EXPERT_ACTION), low, high, tolerance).mean().item()


def match_by_eps(
    first: list[Checkpoint], second: list[Checkpoint], *, within: float = 0.2
) -> tuple[Checkpoint, Checkpoint] | None:
    """The pair with the closest ``eps`` (relative gap at most ``within``), later rounds on ties.

    Pairs where either ``eps`` is 0 are skipped: no mistake was seen, so ``eps`` is
    not estimable there.
    """
    best, best_key = None, None
    for a in first:
        for b in second:
            if not (a.eps > 0 and b.eps > 0):
                continue
            gap = abs(a.eps - b.eps) / max(a.eps, b.eps)
            if gap <= within:
                key = (gap, -(a.round + b.round))
                if best_key is None or key < best_key:
                    best, best_key = (a, b), key
    return best


def state_drift(
    learner_obs: torch.Tensor, expert_obs: torch.Tensor, reference_obs: torch.Tensor, *, buckets: int = 10
) -> tuple[torch.Tensor, torch.Tensor]:
    """How far the learner's states are from the expert's, per stretch of the episode.

    The distance of each state to its nearest expert state (observations scaled by
    the expert states' standard deviation), averaged over the states of each of
    ``buckets`` equal stretches of time; the same for held-out expert episodes
    (``reference_obs``) gives the level that means "no drift".

    Args:
        learner_obs: ``[episodes, T, d]`` the learner's own observations.
        expert_obs: ``[N, d]`` expert states (the reference set).
        reference_obs: ``[episodes, T, d]`` held-out expert episodes.

    Returns:
        ``(learner, expert)`` mean nearest-neighbour distances, ``[buckets]`` each.
    """
    scale = expert_obs.std(0).clamp_min(1e-6)
    bank = expert_obs / scale

    def per_bucket(obs: torch.Tensor) -> torch.Tensor:
        out = []
        for chunk in obs.chunk(buckets, dim=1):
            x = (chunk.reshape(-1, chunk.shape[-1]) / scale)
            out.append(torch.cdist(x, bank).amin(-1).mean())
        return torch.stack(out)

    return per_bucket(learner_obs), per_bucket(reference_obs)
