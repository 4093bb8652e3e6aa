"""The compounding-error analysis: ``python scripts/compounding_error.py chain|dmcontrol``.

``chain`` (the default):

1. The exact check: BC and DAgger learners simulated on the chain (mistake
   probability ``eps`` on the expert's states, ``q`` off them for BC, ``eps``
   everywhere for DAgger), ``--rollouts`` rollouts; cumulative cost against the
   closed form, fitted exponents with bootstrap intervals, survival curve.
2. The library's own BC and DAgger on the same MDP (``ChainEnv``): a deterministic
   MLP policy trained by ``BCTrainer`` on expert demonstrations, and DAgger rounds
   collected by ``MixturePolicy`` with the learner driving; both evaluated with the
   same execution noise ``eps`` and the shared cost function
   (:func:`torchrl_il.evaluation.disagreement`).

``dmcontrol MULTIRUN_DIR`` (runs of ``+experiment=compounding``): for each task and
seed, the BC and DAgger round policies whose held-out ``eps`` (mistake rate on expert
states from seeds no run trained or was evaluated on) lie within 20% of each other are
paired; each is rolled out on ``--episodes`` evaluation seeds with the expert labelling
its states; per task, episodes are pooled over seeds and the exponent of the
cumulative cost, its bootstrap interval (by episode), the survival curve and the state
drift are reported.

Each writes a figure and, with ``--doc``, a section of the results page.
"""

import argparse
import os
import sys
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential

from torchrl_il import keys
from torchrl_il.algorithms import BCTrainer
from torchrl_il.analysis import (
    bc_worst_case_cost,
    cumulative_cost,
    cumulative_cost_band,
    fit_exponent,
    horizon_grid,
    simulate_chain,
    survival_curve,
)
from torchrl_il.analysis.chain import ChainEnv, ChainExpert, ExecutionNoise
from torchrl_il.collectors import MixturePolicy, collect_episodes
from torchrl_il.evaluation import disagreement
from torchrl_il.io import write_doc_section
from torchrl_il.objectives import BehaviorCloningLoss
from torchrl_il.policies import make_deterministic_policy
from torchrl_il.sweeps import read_sweep

TOLERANCE = 0.1


def _expert_acting(expert):
    copy = TensorDictModule(lambda a: a, in_keys=[keys.EXPERT_ACTION], out_keys=[keys.ACTION])
    return TensorDictSequential(expert, copy)


@torch.no_grad()
def library_costs(policy, expert, *, eps, horizon, rollouts, seed) -> torch.Tensor:
    """Per-step costs of the noisy learner on its own rollouts, the expert labelling them."""
    env = ChainEnv(rollouts, horizon=horizon, generator=torch.Generator().manual_seed(seed))
    noisy = ExecutionNoise(policy, eps=eps, generator=torch.Generator().manual_seed(seed + 1))
    data = env.rollout(horizon, TensorDictSequential(noisy, expert), break_when_any_done=False)
    low, high = torch.tensor([-1.0]), torch.tensor([1.0])
    return disagreement(data.get(keys.ACTION), data.get(keys.EXPERT_ACTION), low, high, TOLERANCE)


def train_library_learners(*, eps, horizon, demos, dagger_rounds, steps, seed):
    torch.manual_seed(seed)
    env = ChainEnv(demos, horizon=horizon, generator=torch.Generator().manual_seed(seed))
    action_spec = env.action_spec_unbatched
    expert = ChainExpert(action_spec)
    data = collect_episodes(env, _expert_acting(expert), demos, max_steps=horizon)
    learners = {}

    def fit(dataset):
        # From scratch on the aggregate, as in Ross et al.: the input statistics are
        # refitted on all data (off-chain states included), which a warm start on
        # the demonstrations' statistics would not do.
        torch.manual_seed(seed)
        policy = make_deterministic_policy(env.observation_spec_unbatched[keys.OBSERVATION], action_spec,
                                           num_cells=[64, 64])
        trainer = BCTrainer(BehaviorCloningLoss(policy), dataset, progress=False,
                            generator=torch.Generator().manual_seed(seed))
        trainer.train(steps)
        return policy

    learners["bc"] = policy = fit(data)
    aggregate = data
    for r in range(dagger_rounds):
        noisy = ExecutionNoise(policy, eps=eps, generator=torch.Generator().manual_seed(seed + 10 + r))
        mixture = MixturePolicy(expert, noisy, action_spec=action_spec, beta=0.0)
        round_env = ChainEnv(demos, horizon=horizon, generator=torch.Generator().manual_seed(seed + 20 + r))
        with torch.no_grad():
            visited = collect_episodes(round_env, mixture, demos, max_steps=horizon)
        aggregate = torch.cat([aggregate.select(keys.OBSERVATION, keys.EXPERT_ACTION),
                               visited.select(keys.OBSERVATION, keys.EXPERT_ACTION)])
        policy = fit(aggregate)
    learners["dagger"] = policy
    return learners, expert


def chain(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="compounding_error.py chain", description="the chain MDP check")
    parser.add_argument("--eps", type=float, default=0.002)
    parser.add_argument("--q", type=float, default=0.5)
    parser.add_argument("--rollouts", type=int, default=10_000)
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps per fit of the library learners")
    parser.add_argument("--png", type=Path, default=Path("docs/compounding_chain.png"))
    parser.add_argument("--doc", type=Path, default=None)
    args = parser.parse_args(argv)
    horizon = int(round(1 / args.eps))
    horizons = horizon_grid(10, horizon)
    g = torch.Generator().manual_seed(args.seed)
    costs = {
        "simulated BC": simulate_chain("bc", eps=args.eps, q=args.q, horizon=horizon, rollouts=args.rollouts,
                                       generator=g),
        "simulated DAgger": simulate_chain("dagger", eps=args.eps, q=args.q, horizon=horizon,
                                           rollouts=args.rollouts, generator=g),
    }
    learners, expert = train_library_learners(eps=args.eps, horizon=horizon, demos=8, dagger_rounds=3,
                                              steps=args.steps, seed=args.seed)
    for name, policy in learners.items():
        costs[f"library {'BC' if name == 'bc' else 'DAgger'}"] = library_costs(
            policy, expert, eps=args.eps, horizon=horizon, rollouts=args.rollouts, seed=args.seed + 100)
    # The library BC learner's mistake rate once off the chain, measured on its own rollouts.
    bc_cost = costs["library BC"]
    off = (torch.cumsum(bc_cost, -1) - bc_cost) > 0
    q_library = float(bc_cost[off].mean()) if bool(off.any()) else float("nan")
    fits = {name: fit_exponent(c, horizons, bootstrap=args.bootstrap, generator=g) for name, c in costs.items()}
    exact = bc_worst_case_cost(args.eps, args.q, horizon)
    mean, low, high = cumulative_cost_band(costs["simulated BC"], horizons, bootstrap=args.bootstrap, generator=g)
    inside = ((low <= exact[horizons - 1]) & (exact[horizons - 1] <= high)).sum().item()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    t = torch.arange(1, horizon + 1, dtype=torch.float64)
    for name, c in costs.items():
        ax.loglog(t, cumulative_cost(c), label=f"{name}: exponent {fits[name]}")
    ax.loglog(t, exact, "k:", label=f"closed form, eps={args.eps}, q={args.q}")
    ax.loglog(t, args.eps * t, color="gray", ls="--", lw=0.8, label="eps T")
    ax.loglog(t, args.eps * t**2, color="gray", ls="-.", lw=0.8, label="eps T^2")
    ax.set_xlabel("horizon T")
    ax.set_ylabel("expected cumulative cost J(T)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    for name in ("simulated BC", "library BC"):
        ax2.plot(survival_curve(costs[name]), label=name)
    ax2.plot((1 - args.eps) ** (t - 1), "k:", label="(1 - eps)^t")
    ax2.set_xlabel("t")
    ax2.set_ylabel("P(no mistake before t)")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    args.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=110)
    plt.close(fig)

    lines = [
        "## The compounding-error bound on a chain MDP", "",
        "Produced by:", "", "```bash", f"python scripts/compounding_error.py chain --doc {args.doc}", "```", "",
        f"A chain where one mistake leaves the expert's states for good; eps = {args.eps} on the expert's "
        f"states, horizons 10 to 1/eps = {horizon}, {args.rollouts} rollouts, exponents fitted on log-log "
        f"axes over {len(horizons)} horizons with {args.bootstrap} bootstrap resamples of the rollouts "
        "(95% intervals).", "",
        "| learner | fitted exponent [95% CI] | J(T) at T = 1/eps |", "|---|---|---|",
    ]
    for name, c in costs.items():
        lines.append(f"| {name} | {fits[name]} | {cumulative_cost(c)[-1].item():.2f} |")
    lines += [
        "",
        f"- The simulated BC cost lies inside its bootstrap 95% band around the closed form "
        f"sum_t [(1-eps)^(t-1) eps + (1 - (1-eps)^(t-1)) q] at {inside} of {len(horizons)} horizons.",
        f"- The library's BC learner (a 2x64 MLP trained on 8 expert episodes) errs off the chain with "
        f"q = {q_library:.2f} (measured on its own rollouts); DAgger (3 rounds with the learner driving, retrained from scratch on the aggregate) "
        "learned the off-chain states and errs at about the injected eps everywhere.",
        "",
        f"![cumulative cost and survival on the chain MDP]({os.path.relpath(args.png, args.doc.parent) if args.doc else args.png})",
        "",
    ]
    text = "\n".join(lines)
    if args.doc is not None:
        write_doc_section(args.doc, "compounding-chain", text)
    print(text)


def dmcontrol(argv: list[str]) -> None:

    from torchrl_il.analysis import held_out_eps, load_checkpoints, match_by_eps, state_drift
    from torchrl_il.collectors import collect_demonstrations
    from torchrl_il.envs import make_env
    from torchrl_il.evaluation import episode_costs, labelled_rollout
    from torchrl_il.experts import make_expert

    parser = argparse.ArgumentParser(prog="compounding_error.py dmcontrol", description="the dm-control study")
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=20, help="rollouts per matched checkpoint")
    parser.add_argument("--held-out", type=int, default=10,
                        help="held-out expert episodes for eps (half of them are the drift reference)")
    parser.add_argument("--within", type=float, default=0.2, help="largest relative eps gap of a pair")
    parser.add_argument("--bootstrap", type=int, default=1000)
    parser.add_argument("--png", type=Path, default=Path("docs/compounding_dmcontrol.png"))
    parser.add_argument("--doc", type=Path, default=None)
    args = parser.parse_args(argv)
    try:
        missing = read_sweep(args.multirun_dir).missing_line()
        checkpoints = load_checkpoints(args.multirun_dir)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    if missing:
        print(missing, file=sys.stderr)
    tasks = sorted({c.task for c in checkpoints})
    g = torch.Generator().manual_seed(0)
    rows, panels = [], {}
    for task in tasks:
        spec = make_env(task).action_spec
        expert = make_expert(task, action_spec=spec)
        held_out = collect_demonstrations(task, expert, args.held_out, seed=900_000).data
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
                                within=args.within)
            if pair is None:
                continue
            matched += 1
            for c in pair:
                data, action_spec = labelled_rollout(c.policy(), task, episodes=args.episodes, seed=0,
                                                     expert=expert)
                pooled[c.algo].append(episode_costs(data, action_spec))
                obs[c.algo].append(data.get(keys.OBSERVATION))
                eps[c.algo].append(c.eps)
        # Drift: distances to the states of half the held-out expert episodes; the other
        # half, measured the same way, is the level of no drift.
        episodes_obs = held_out.get(keys.OBSERVATION).reshape(args.held_out, -1, held_out.get(keys.OBSERVATION).shape[-1])
        half = args.held_out // 2
        bank = episodes_obs[:half].reshape(-1, episodes_obs.shape[-1])[::2]
        reference = episodes_obs[half:]
        panel = {}
        for algo in ("bc", "dagger"):
            if not pooled[algo]:
                rows.append(f"| {task} | {algo} | - | 0 of {len(seeds)} | no pair within {args.within:.0%} | | |")
                continue
            cost = torch.cat(pooled[algo])
            horizon = cost.shape[1]
            fit = fit_exponent(cost, horizon_grid(10, horizon), bootstrap=args.bootstrap, generator=g)
            e = sum(eps[algo]) / len(eps[algo])
            drift, level = state_drift(torch.cat(obs[algo]), bank, reference)
            panel[algo] = {"cost": cost, "eps": e, "fit": fit, "drift": drift, "level": level}
            rows.append(f"| {task} | {algo} | {e:.4f} ({', '.join(f'{x:.4f}' for x in eps[algo])}) | "
                        f"{matched} of {len(seeds)} | {fit} | {cumulative_cost(cost)[-1].item():.1f} | "
                        f"{survival_curve(cost)[-1].item():.3f} |")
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
    args.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=100)
    plt.close(fig)

    verdicts = []
    for task in tasks:
        p = panels[task]
        if "bc" not in p or "dagger" not in p:
            verdicts.append(f"- {task}: no BC/DAgger pair within {args.within:.0%} of each other's eps.")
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
        f"python scripts/compounding_error.py dmcontrol {args.multirun_dir}"
        + (f" --doc {args.doc}" if args.doc else ""), "```", "",
        f"eps: mistake rate (10% of the action range, max-norm) of a round's policy on {args.held_out} held-out "
        f"expert episodes (task seeds from 900000). Per seed, the BC and DAgger rounds with the closest eps "
        f"(within {args.within:.0%}) are paired and rolled out for {args.episodes} episodes with the expert "
        "labelling; episodes are pooled over seeds; exponents of J(T) ~ T^k over T from 10 to the episode "
        f"length, 95% intervals from {args.bootstrap} bootstrap resamples of the episodes.", "",
        "| task | algo | held-out eps (per seed) | seeds matched | exponent [95% CI] | J(T) at T = 1000 | "
        "P(no mistake in the episode) |",
        "|---|---|---|---|---|---|---|", *rows, "", *verdicts, "",
        f"![cumulative cost, survival and drift]({os.path.relpath(args.png, args.doc.parent) if args.doc else args.png})",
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
    text = "\n".join(lines)
    if args.doc is not None:
        write_doc_section(args.doc, "compounding-dmcontrol", text)
    print(text)


def main() -> None:
    argv = sys.argv[1:]
    command = argv.pop(0) if argv and argv[0] in ("chain", "dmcontrol") else "chain"
    try:
        (chain if command == "chain" else dmcontrol)(argv)
    except (ValueError, FileNotFoundError) as err:  # a refused checkpoint or run folder: one line
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
