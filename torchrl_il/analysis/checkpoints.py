"""The compounding-error study on dm-control: BC and DAgger checkpoints at matched eps.

For each run of an interactive multirun (every round's policy saved under
``interactive/policies``), the held-out mistake rate ``eps`` of each round's policy
is measured on expert states it was never trained on, with the same cost as
everywhere (:func:`torchrl_il.evaluation.disagreement`). BC and DAgger checkpoints
of the same task and seed whose ``eps`` lie within a tolerance of each other are
paired, and each is rolled out on its own for the per-step cost along its
trajectories: the exponent of the cumulative cost up to ``1/eps``, its per-step rate at
large horizons, the mistake rate on the learner's own states, the survival curve and
the drift of its states from the expert's (:func:`compounding_row`, :func:`dmcontrol_section`).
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
    ExponentFit,
    cumulative_cost,
    fit_exponent,
    fit_range,
    fit_up_to_one_over_eps,
    horizon_grid,
    on_policy_eps,
    survival_curve,
)
from torchrl_il.config import read_run_config
from torchrl_il.collectors import collect_demonstrations
from torchrl_il.envs import action_bounds, make_env
from torchrl_il.evaluation import alive_mask, disagreement, episode_costs, labelled_rollout
from torchrl_il.experts import make_expert
from torchrl_il.io import CheckpointError, load_torch_file
from torchrl_il.objectives import build_learner
from torchrl_il.sweeps import read_sweep

__all__ = [
    "COLUMNS",
    "Checkpoint",
    "CompoundingRow",
    "MIN_REACH",
    "compounding_row",
    "dmcontrol_section",
    "held_out_eps",
    "load_checkpoints",
    "load_policy_weights",
    "match_by_eps",
    "row_cells",
    "state_drift",
    "verdict",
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

#: The shortest 1/eps, in steps, over which the study fits an exponent: below it the
#: range from ``min(10, 1/(4 eps))`` to ``1/eps`` is too short for a slope on log-log axes.
MIN_REACH = 20


@dataclass
class CompoundingRow:
    """The numbers of one learner's row: its matched round policies of one task, pooled over seeds.

    ``eps`` is the mean held-out ``eps`` of the seeds (the pairing's), ``own`` the
    on-policy ``eps`` of the pooled episodes (:func:`on_policy_eps`, which is
    ``J(T_max) / T_max``), ``late`` the per-step cost over the last half of the
    episode (``J(T) / T`` at large ``T``), ``survival`` the share of episodes with no
    mistake in their first ``reach`` steps and ``first`` the mean cost of the first step.
    """

    held_out: list[float]
    on_policy: list[float]
    eps: float
    own: float
    horizon: int
    reach: int
    span: tuple[int, int] | None
    fit: ExponentFit
    whole: ExponentFit
    late: float
    survival: float
    first: float
    cost: torch.Tensor


def compounding_row(costs: list[torch.Tensor], held_out: list[float], alive: list[torch.Tensor] | None = None, *,
                    min_reach: int = MIN_REACH, bootstrap: int = 1000,
                    generator: torch.Generator | None = None) -> CompoundingRow:
    """One learner's row from its per-seed costs along its own rollouts and its per-seed held-out ``eps``.

    The exponent is fitted over ``T`` up to about ``1 / eps`` of the row's held-out
    ``eps`` (:func:`~torchrl_il.analysis.compounding.fit_up_to_one_over_eps`; not
    measurable under ``min_reach`` steps) and, for contrast, over ``T`` from 10 to the
    episode length.

    Args:
        costs: per seed, ``[episodes, T]`` per-step costs of the seed's matched policy.
        held_out: per seed, the policy's held-out ``eps``.
        alive: per seed, ``[episodes, T]`` the steps each episode took (all by default).
        min_reach: the shortest ``1 / eps`` that is fitted.
        bootstrap: bootstrap resamples of the episodes.
        generator: random numbers for the resampling.

    Raises:
        ValueError: no seed, or a number of held-out ``eps`` other than of costs.
    """
    if not costs or len(costs) != len(held_out):
        raise ValueError(f"{len(costs)} seeds of costs and {len(held_out)} held-out eps: one of each per seed")
    alive = [None] * len(costs) if alive is None else alive
    cost = torch.cat(costs)
    alive_all = None if any(a is None for a in alive) else torch.cat(alive)
    horizon = cost.shape[1]
    eps = sum(held_out) / len(held_out)
    reach, fit = fit_up_to_one_over_eps(cost, eps, min_reach=min_reach, bootstrap=bootstrap, generator=generator)
    return CompoundingRow(
        held_out=list(held_out),
        on_policy=[on_policy_eps(c, a) for c, a in zip(costs, alive)],
        eps=eps,
        own=on_policy_eps(cost, alive_all),
        horizon=horizon,
        reach=reach,
        span=fit_range(eps, horizon, min_reach=min_reach),
        fit=fit,
        whole=fit_exponent(cost, horizon_grid(10, horizon), bootstrap=bootstrap, generator=generator),
        late=on_policy_eps(cost, alive_all, from_step=horizon // 2),
        survival=(cost[:, :reach].sum(-1) == 0).double().mean().item(),
        first=cost[:, 0].double().mean().item(),
        cost=cost,
    )


def _per_seed(values: list[float]) -> str:
    return f"{sum(values) / len(values):.4f} ({', '.join(f'{x:.4f}' for x in values)})"


def _times(value: float, of: float) -> str:
    return f"{value / of:.1f}x" if of > 0 else "-"


def row_cells(row: CompoundingRow) -> list[str]:
    """The table cells of a row after its task and algorithm, in the order of :data:`COLUMNS`."""
    span = f"{row.span[0]} to {row.span[1]}" if row.span else "-"
    return [_per_seed(row.held_out), f"{row.own:.4f} ({', '.join(f'{x:.4f}' for x in row.on_policy)})",
            str(row.reach), span, str(row.fit), str(row.whole), f"{row.late:.4f}", f"{row.survival:.3f}"]


#: The table's columns after task, algo and seeds matched.
COLUMNS = ("held-out eps (per seed)", "on-policy eps (per seed)", "1/eps", "fit range T",
           "exponent, T to 1/eps [95% CI]", "exponent, T 10 to T_max, for contrast",
           "J(T)/T at large T", "P(no mistake in the first 1/eps steps)")


def _compare_exponents(b: ExponentFit, d: ExponentFit) -> str:
    if not (b.estimable and d.estimable):
        why = "; ".join(f"{name}: {f.reason or 'no mistake seen'}" for name, f in (("BC", b), ("DAgger", d))
                        if not f.estimable)
        return f"the exponent up to 1/eps is not measurable ({why})"
    if b.low > d.high:
        return f"up to 1/eps, BC's exponent ({b}) is above DAgger's ({d}) and the intervals do not overlap"
    if b.exponent > d.exponent + 0.005:
        return f"up to 1/eps, BC's exponent ({b}) is above DAgger's ({d}), but the intervals overlap"
    if abs(b.exponent - d.exponent) <= 0.005:
        return f"up to 1/eps, BC's exponent ({b}) is the same as DAgger's ({d})"
    return f"up to 1/eps, BC's exponent ({b}) is not above DAgger's ({d})"


def verdict(task: str, bc: CompoundingRow, dagger: CompoundingRow) -> str:
    """A task's verdict line: the exponents up to ``1/eps``, ``J(T)/T`` at large ``T``, the on-policy ``eps``."""
    if dagger.late > 0:
        late = (f"BC's J(T)/T at large T is {_times(bc.late, dagger.late)} DAgger's "
                f"({bc.late:.4f} against {dagger.late:.4f})")
    else:
        late = f"J(T)/T at large T is {bc.late:.4f} for BC and {dagger.late:.4f} for DAgger"
    own = (f"on its own states BC errs at {bc.own:.4f} ({_times(bc.own, bc.eps)} its held-out eps) "
           f"and DAgger at {dagger.own:.4f} ({_times(dagger.own, dagger.eps)})")
    return f"- {task}: {_compare_exponents(bc.fit, dagger.fit)}; {late}; {own}."


def dmcontrol_section(checkpoints: list[Checkpoint], *, multirun_dir: str | Path, episodes: int = 20,
                      held_out_episodes: int = 10, within: float = 0.2, bootstrap: int = 1000,
                      png: Path = Path("docs/compounding_dmcontrol.png"), doc: Path | None = None) -> str:
    """BC against DAgger at matched held-out ``eps`` on dm-control: the page section and its figure.

    For each task and seed, the BC and DAgger round policies whose held-out ``eps``
    (:func:`held_out_eps` on ``held_out_episodes`` expert episodes from task seeds no
    run trained or was evaluated on) lie within ``within`` of each other are paired
    (:func:`match_by_eps`); each is rolled out on ``episodes`` evaluation seeds with the
    expert labelling its states; per task, episodes are pooled over seeds and the
    exponent of the cumulative cost up to ``1/eps``, its bootstrap interval, ``J(T)/T``
    at large ``T``, the on-policy ``eps``, the survival curve and the state drift
    (:func:`state_drift`) are reported (:func:`compounding_row`).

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
    table, panels = [], {}
    for task in tasks:
        spec = make_env(task).action_spec
        expert = make_expert(task, action_spec=spec)
        held_out = collect_demonstrations(task, expert, held_out_episodes, seed=900_000).data
        mine = [c for c in checkpoints if c.task == task]
        for c in mine:
            c.eps = held_out_eps(c.policy(), held_out, spec)
        runs = {"bc": {"cost": [], "alive": [], "obs": [], "eps": []},
                "dagger": {"cost": [], "alive": [], "obs": [], "eps": []}}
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
                runs[c.algo]["cost"].append(episode_costs(data, action_spec))
                runs[c.algo]["alive"].append(alive_mask(data))
                runs[c.algo]["obs"].append(data.get(keys.OBSERVATION))
                runs[c.algo]["eps"].append(c.eps)
        # Drift: distances to the states of half the held-out expert episodes; the other
        # half, measured the same way, is the level of no drift.
        held_out_obs = held_out.get(keys.OBSERVATION)
        episodes_obs = held_out_obs.reshape(held_out_episodes, -1, held_out_obs.shape[-1])
        half = held_out_episodes // 2
        bank = episodes_obs[:half].reshape(-1, episodes_obs.shape[-1])[::2]
        reference = episodes_obs[half:]
        panel = {}
        for algo in ("bc", "dagger"):
            r = runs[algo]
            if not r["cost"]:
                table.append((task, algo, f"0 of {len(seeds)}", None))
                continue
            row = compounding_row(r["cost"], r["eps"], r["alive"], bootstrap=bootstrap, generator=g)
            drift, level = state_drift(torch.cat(r["obs"]), bank, reference)
            panel[algo] = {"row": row, "drift": drift, "level": level}
            table.append((task, algo, f"{matched} of {len(seeds)}", row))
        panels[task] = panel

    _figure(tasks, panels, png)
    return _section_text(tasks, panels, table, multirun_dir=multirun_dir, episodes=episodes,
                         held_out_episodes=held_out_episodes, within=within, bootstrap=bootstrap, png=png, doc=doc)


def _figure(tasks: list[str], panels: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, len(tasks), figsize=(5 * len(tasks), 14), squeeze=False)
    for col, task in enumerate(tasks):
        for algo, p in panels[task].items():
            row = p["row"]
            cost, eps = row.cost, row.eps
            t = torch.arange(1, cost.shape[1] + 1, dtype=torch.float64)
            line, = axes[0][col].loglog(t, cumulative_cost(cost), label=f"{algo}: exponent to 1/eps {row.fit}")
            axes[0][col].loglog(t, eps * t, ls="--", lw=0.8, color=line.get_color(), label=f"{algo} eps T")
            axes[0][col].loglog(t, eps * t**2, ls=":", lw=0.8, color=line.get_color(), label=f"{algo} eps T^2")
            axes[0][col].axvline(row.reach, color=line.get_color(), lw=0.6, alpha=0.6, label=f"{algo} 1/eps")
            axes[1][col].plot(survival_curve(cost), color=line.get_color(), label=f"{algo}")
            axes[1][col].plot((1 - eps) ** (t - 1), ls="--", color=line.get_color(), lw=0.8,
                              label=f"{algo} (1 - eps)^t")
            xs = torch.linspace(0, cost.shape[1], len(p["drift"]) + 1)[:-1] + cost.shape[1] / len(p["drift"]) / 2
            axes[2][col].plot(xs, p["drift"], marker="o", color=line.get_color(), label=algo)
            axes[2][col].plot(xs, p["level"], color="gray", ls=":", label="held-out expert" if algo == "bc" else None)
            per_step = cost.double().mean(0)
            window = min(20, cost.shape[1])  # a moving average, so the curve is readable at 1000 steps
            smooth = torch.nn.functional.avg_pool1d(per_step.view(1, 1, -1), window, stride=1).view(-1)
            axes[3][col].plot(torch.arange(len(smooth)) + window // 2, smooth, color=line.get_color(), label=algo)
            axes[3][col].axhline(eps, color=line.get_color(), ls="--", lw=0.8, label=f"{algo} held-out eps")
            axes[3][col].axhline(row.own, color=line.get_color(), ls=":", lw=0.8, label=f"{algo} on-policy eps")
        axes[0][col].set_title(task)
        axes[0][col].set_xlabel("horizon T")
        axes[0][col].set_ylabel("cumulative cost J(T)")
        axes[1][col].set_xlabel("t")
        axes[1][col].set_ylabel("P(no mistake before t)")
        axes[2][col].set_xlabel("t")
        axes[2][col].set_ylabel("distance to nearest expert state")
        axes[3][col].set_xlabel("t")
        axes[3][col].set_ylabel("mean cost at step t (20-step average)")
        for row_axes in axes:
            row_axes[col].legend(fontsize=6)
            row_axes[col].grid(alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)


def _section_text(tasks, panels, table, *, multirun_dir, episodes, held_out_episodes, within, bootstrap,
                  png, doc) -> str:
    rows = [row for *_, row in table if row is not None]
    horizons = sorted({row.horizon for row in rows})
    t_max = str(horizons[0]) if len(horizons) == 1 else "T_max"
    columns = [c.replace("T_max", t_max) for c in COLUMNS]
    lines_of_table = []
    for task, algo, matched, row in table:
        cells = row_cells(row) if row is not None else ["-", "-", "-", "-", f"no pair within {within:.0%}",
                                                          "-", "-", "-"]
        lines_of_table.append("| " + " | ".join([task, algo, matched, *cells]) + " |")

    verdicts, reaches, first = [], [], []
    for task in tasks:
        p = panels[task]
        if "bc" not in p or "dagger" not in p:
            verdicts.append(f"- {task}: no BC/DAgger pair within {within:.0%} of each other's eps.")
            continue
        verdicts.append(verdict(task, p["bc"]["row"], p["dagger"]["row"]))
        reaches.append(f"{p['bc']['row'].reach} for BC and {p['dagger']['row'].reach} for DAgger on {task}")
        first.append(f"{task} {p['bc']['row'].first:.2f} (BC, {_times(p['bc']['row'].first, p['bc']['row'].eps)} "
                     f"its held-out eps) and {p['dagger']['row'].first:.2f} (DAgger, "
                     f"{_times(p['dagger']['row'].first, p['dagger']['row'].eps)})")
    short = [f"{task} {algo}" for task, algo, _, row in table if row is not None and row.span is None]
    late_from = ", ".join(sorted({str(row.horizon // 2) for row in rows})) or "T_max/2"

    why = ("Why the fit ends at 1/eps: a learner that errs at rate eps has made its first mistake within about "
           f"1/eps steps in most episodes (1 - (1 - eps)^(1/eps) is about {1 - math.exp(-1):.0%}; the last column "
           "is the share measured without one), and from there J(T) grows at a "
           "steady per-step rate, BC's and DAgger's alike, so a fit that runs far beyond 1/eps tends to 1 "
           "whatever happened before; the difference the theory speaks of (eps T^2 against eps T) is in the "
           "first 1/eps steps.")
    where = (f" Here 1/eps is {'; '.join(reaches)}, in steps of an episode of {t_max}." if reaches else "")
    if short:
        where += (f" Where 1/eps is under {MIN_REACH} steps ({', '.join(short)}) the range is too short for a "
                  "slope, and the exponent is reported as not measurable.")
    lines = [
        "## Compounding errors on dm-control: BC against DAgger at matched eps", "",
        "Produced by:", "", "```bash", "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=compounding",
        f"python scripts/compounding_error.py dmcontrol {multirun_dir}"
        + (f" --doc {doc}" if doc else ""), "```", "",
        f"held-out eps: mistake rate (10% of the action range, max-norm) of a round's policy on {held_out_episodes} "
        f"held-out expert episodes (task seeds from 900000). Per seed, the BC and DAgger rounds with the closest "
        f"held-out eps (within {within:.0%}) are paired and rolled out for {episodes} episodes with the expert "
        "labelling; episodes are pooled over seeds. on-policy eps: the mistake rate on the states the learner "
        "visits in those rollouts, its mistakes over all their steps, which is also J(T_max)/T_max. The "
        "exponent of J(T) ~ T^k is fitted over T from min(10, 1/(4 eps)) to 1/eps (the fit range column), "
        "eps being the row's held-out eps (the mean over its seeds), and, for contrast, over T from 10 to the "
        f"episode length; 95% intervals from {bootstrap} bootstrap resamples of the episodes. J(T)/T at large "
        f"T: the mean per-step cost over steps t >= {late_from} (the last half of the episode), the rate "
        "J(T) grows at once the learner has made its mistakes.", "",
        why + where, "",
        "| task | algo | seeds matched | " + " | ".join(columns) + " |",
        "|" + "---|" * (3 + len(columns)), *lines_of_table, "", *verdicts, "",
        f"![cumulative cost, survival and drift]({os.path.relpath(png, doc.parent) if doc else png})",
        "",
        "Rows of the figure: cumulative cost on log-log axes with the eps T and eps T^2 lines from the held-out "
        "eps and 1/eps marked; the survival curve against (1 - eps)^t; the distance of the learner's states to "
        "the nearest state of half the held-out expert episodes (observations scaled by their standard "
        "deviation), over the episode, beside the same distance for the other half (the level of no drift); "
        "the mean per-step cost against t beside the held-out and on-policy eps.", "",
    ]
    if first:
        lines += ["The mean cost of the first step, from the initial states, J(1): " + "; ".join(first) + ".", ""]
    return "\n".join(lines)
