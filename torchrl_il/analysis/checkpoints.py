"""The compounding-error study on dm-control: BC and DAgger checkpoints at matched eps.

For each run of an interactive multirun (every round's policy saved under
``interactive/policies``), the held-out mistake rate ``eps`` of each round's policy
is measured on expert states it was never trained on, with the same cost as
everywhere (:func:`torchrl_il.evaluation.disagreement`). BC and DAgger checkpoints
of the same task and seed whose ``eps`` lie within a tolerance of each other are
paired, and each is rolled out on its own for the per-step cost along its
trajectories, the survival curve and the drift of its states from the expert's
(:func:`dmcontrol_section`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, set_interaction_type

from torchrl_il import keys
from torchrl_il.analysis.compounding import (
    cumulative_cost,
    fit_exponent,
    fit_up_to_one_over_eps,
    horizon_grid,
    survival_curve,
)
from torchrl_il.config import read_run_config
from torchrl_il.collectors import collect_demonstrations
from torchrl_il.envs import action_bounds, make_env
from torchrl_il.evaluation import disagreement, episode_costs, labelled_rollout
from torchrl_il.experts import make_expert
from torchrl_il.io import CheckpointError, load_torch_file
from torchrl_il.objectives import build_learner
from torchrl_il.sweeps import read_sweep

__all__ = [
    "Checkpoint",
    "dmcontrol_section",
    "held_out_eps",
    "load_checkpoints",
    "load_policy_weights",
    "match_by_eps",
    "state_drift",
]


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
        policy, _ = build_learner(cfg, env.observation_spec[keys.OBSERVATION], env.action_spec)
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
    for run in read_sweep(multirun_dir, require=False).run_dirs:
        res = run.results
        if res["algo"] not in algos or "rounds" not in res:
            continue
        cfg = OmegaConf.to_container(read_run_config(run.path), resolve=True)
        for record, path in run.round_policies():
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


# -- the study's section of the results page --------------------------------------------


def dmcontrol_section(checkpoints: list[Checkpoint], *, multirun_dir: str | Path, episodes: int = 20,
                      held_out_episodes: int = 10, within: float = 0.2, bootstrap: int = 1000,
                      png: Path = Path("docs/compounding_dmcontrol.png"), doc: Path | None = None) -> str:
    """BC against DAgger at matched held-out ``eps`` on dm-control: the page section and its figure.

    For each task and seed, the BC and DAgger round policies whose held-out ``eps``
    (:func:`held_out_eps` on ``held_out_episodes`` expert episodes from task seeds no
    run trained or was evaluated on) lie within ``within`` of each other are paired
    (:func:`match_by_eps`); each is rolled out on ``episodes`` evaluation seeds with the
    expert labelling its states; per task, episodes are pooled over seeds and the
    exponent of the cumulative cost, its bootstrap interval, the survival curve and the
    state drift (:func:`state_drift`) are reported.

    Args:
        checkpoints: the round policies (:func:`load_checkpoints`).
        multirun_dir: their folder, as the section's command line names it.
        episodes: rollouts per matched checkpoint.
        held_out_episodes: held-out expert episodes for ``eps`` (half of them are the drift reference).
        within: the largest relative ``eps`` gap of a pair.
        bootstrap: bootstrap resamples of the episodes.
        png: where the figure goes.
        doc: the results page the section's command line names.

    Returns:
        The markdown section.
    """
    tasks = sorted({c.task for c in checkpoints})
    g = torch.Generator().manual_seed(0)
    rows, panels = [], {}
    for task in tasks:
        spec = make_env(task).action_spec
        expert = make_expert(task, action_spec=spec)
        held_out = collect_demonstrations(task, expert, held_out_episodes, seed=900_000).data
        mine = [c for c in checkpoints if c.task == task]
        for c in mine:
            c.eps = held_out_eps(c.policy(), held_out, spec)
        pooled = {"bc": [], "dagger": []}
        obs = {"bc": [], "dagger": []}
        eps = {"bc": [], "dagger": []}
        seeds = sorted({c.seed for c in mine})
        matched = 0
        for seed in seeds:
            pair = match_by_eps([c for c in mine if c.algo == "bc" and c.seed == seed],
                                # Round 0 of DAgger is the expert's demonstrations alone: BC.
                                [c for c in mine if c.algo == "dagger" and c.seed == seed and c.round > 0],
                                within=within)
            if pair is None:
                continue
            matched += 1
            for c in pair:
                data, action_spec = labelled_rollout(c.policy(), task, episodes=episodes, seed=0,
                                                     expert=expert)
                pooled[c.algo].append(episode_costs(data, action_spec))
                obs[c.algo].append(data.get(keys.OBSERVATION))
                eps[c.algo].append(c.eps)
        # Drift: distances to the states of half the held-out expert episodes; the other
        # half, measured the same way, is the level of no drift.
        episodes_obs = held_out.get(keys.OBSERVATION).reshape(held_out_episodes, -1, held_out.get(keys.OBSERVATION).shape[-1])
        half = held_out_episodes // 2
        bank = episodes_obs[:half].reshape(-1, episodes_obs.shape[-1])[::2]
        reference = episodes_obs[half:]
        panel = {}
        for algo in ("bc", "dagger"):
            if not pooled[algo]:
                rows.append(f"| {task} | {algo} | - | 0 of {len(seeds)} | no pair within {within:.0%} | | |")
                continue
            cost = torch.cat(pooled[algo])
            horizon = cost.shape[1]
            e = sum(eps[algo]) / len(eps[algo])
            # Where the theory speaks (T up to about 1/eps), and the whole episode beside it.
            reach, fit = fit_up_to_one_over_eps(cost, e, bootstrap=bootstrap, generator=g)
            whole = fit_exponent(cost, horizon_grid(10, horizon), bootstrap=bootstrap, generator=g)
            own = cost.double().mean().item()  # eps on the learner's own states: the mean cost of its steps
            total = cumulative_cost(cost)[-1].item()
            drift, level = state_drift(torch.cat(obs[algo]), bank, reference)
            panel[algo] = {"cost": cost, "eps": e, "fit": fit, "drift": drift, "level": level}
            rows.append(f"| {task} | {algo} | {e:.4f} ({', '.join(f'{x:.4f}' for x in eps[algo])}) | {own:.4f} | "
                        f"{matched} of {len(seeds)} | {reach} | {fit} | {whole} | {total:.1f} | "
                        f"{total / horizon:.3f} | {survival_curve(cost)[-1].item():.3f} |")
        panels[task] = panel

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, len(tasks), figsize=(5 * len(tasks), 14), squeeze=False)
    for col, task in enumerate(tasks):
        for algo, p in panels[task].items():
            t = torch.arange(1, p["cost"].shape[1] + 1, dtype=torch.float64)
            line, = axes[0][col].loglog(t, cumulative_cost(p["cost"]), label=f"{algo}: exponent {p['fit']}")
            axes[0][col].loglog(t, p["eps"] * t, ls="--", lw=0.8, color=line.get_color(), label=f"{algo} eps T")
            axes[0][col].loglog(t, p["eps"] * t**2, ls=":", lw=0.8, color=line.get_color(), label=f"{algo} eps T^2")
            axes[1][col].plot(survival_curve(p["cost"]), color=line.get_color(), label=f"{algo}")
            axes[1][col].plot((1 - p["eps"]) ** (t - 1), ls="--", color=line.get_color(), lw=0.8,
                              label=f"{algo} (1 - eps)^t")
            xs = torch.linspace(0, p["cost"].shape[1], len(p["drift"]) + 1)[:-1] + p["cost"].shape[1] / len(p["drift"]) / 2
            axes[2][col].plot(xs, p["drift"], marker="o", color=line.get_color(), label=algo)
            axes[2][col].plot(xs, p["level"], color="gray", ls=":", label="held-out expert" if algo == "bc" else None)
            per_step = p["cost"].double().mean(0)
            window = 20  # a moving average, so the curve is readable at 1000 steps
            smooth = torch.nn.functional.avg_pool1d(per_step.view(1, 1, -1), window, stride=1).view(-1)
            axes[3][col].plot(torch.arange(len(smooth)) + window // 2, smooth, color=line.get_color(), label=algo)
            axes[3][col].axhline(p["eps"], color=line.get_color(), ls="--", lw=0.8, label=f"{algo} eps")
        axes[0][col].set_title(task)
        axes[0][col].set_xlabel("horizon T")
        axes[0][col].set_ylabel("cumulative cost J(T)")
        axes[1][col].set_xlabel("t")
        axes[1][col].set_ylabel("P(no mistake before t)")
        axes[2][col].set_xlabel("t")
        axes[2][col].set_ylabel("distance to nearest expert state")
        axes[3][col].set_xlabel("t")
        axes[3][col].set_ylabel("mean cost at step t (20-step average)")
        for row in axes:
            row[col].legend(fontsize=6)
            row[col].grid(alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)

    verdicts = []
    for task in tasks:
        p = panels[task]
        if "bc" not in p or "dagger" not in p:
            verdicts.append(f"- {task}: no BC/DAgger pair within {within:.0%} of each other's eps.")
            continue
        b, d = p["bc"]["fit"], p["dagger"]["fit"]
        if not (b.estimable and d.estimable):
            verdicts.append(f"- {task}: an exponent is not estimable (no mistakes).")
        elif b.low > d.high:
            verdicts.append(f"- {task}: BC's exponent ({b}) is above DAgger's ({d}); the intervals do not overlap.")
        elif b.exponent > d.exponent + 0.005:
            verdicts.append(f"- {task}: BC's exponent ({b}) is above DAgger's ({d}), but the intervals overlap.")
        elif abs(b.exponent - d.exponent) <= 0.005:
            verdicts.append(f"- {task}: BC's exponent ({b}) is the same as DAgger's ({d}).")
        else:
            verdicts.append(f"- {task}: BC's exponent ({b}) is not above DAgger's ({d}).")
    lines = [
        "## Compounding errors on dm-control: BC against DAgger at matched eps", "",
        "Produced by:", "", "```bash", "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=compounding",
        f"python scripts/compounding_error.py dmcontrol {multirun_dir}"
        + (f" --doc {doc}" if doc else ""), "```", "",
        f"eps: mistake rate (10% of the action range, max-norm) of a round's policy on {held_out_episodes} held-out "
        f"expert episodes (task seeds from 900000). Per seed, the BC and DAgger rounds with the closest eps "
        f"(within {within:.0%}) are paired and rolled out for {episodes} episodes with the expert "
        "labelling; episodes are pooled over seeds. The exponent of J(T) ~ T^k is fitted where the theory "
        "speaks, over T up to about 1/eps (from min(10, 1/(4 eps)); past 1/eps every learner has made its "
        "mistake and J(T) grows linearly, so any exponent tends to 1), and, beside it, over T from 10 to the "
        f"episode length; 95% intervals from {bootstrap} bootstrap resamples of the episodes. The learner's "
        "own eps is the mean cost of the steps of its own episodes, beside the held-out expert one; "
        "J(T)/T at the episode length is the mistake rate the whole episode ends with.", "",
        "| task | algo | held-out eps (per seed) | own eps | seeds matched | 1/eps | exponent, T to 1/eps [95% CI] "
        "| exponent, T to 1000 | J(T) at T = 1000 | J(T)/T at T = 1000 | P(no mistake in the episode) |",
        "|---|---|---|---|---|---|---|---|---|---|---|", *rows, "", *verdicts, "",
        f"![cumulative cost, survival and drift]({os.path.relpath(png, doc.parent) if doc else png})",
        "",
        "Rows of the figure: cumulative cost on log-log axes with the eps T and eps T^2 lines from the measured "
        "eps; the survival curve against (1 - eps)^t; the distance of the learner's states to the nearest "
        "state of half the held-out expert episodes (observations scaled by their standard deviation), "
        "over the episode, beside the same distance for the other half (the level of no drift); the mean "
        "per-step cost against t beside the held-out eps.", "",
        "eps is measured on the expert's whole episodes, mostly the states after the swing-up or the reach; "
        "the learner's first steps, from the initial states, are where most of its early mistakes are, "
        "which is why J(1) is far above eps on the swing-ups.", "",
    ]
    return "\n".join(lines)
