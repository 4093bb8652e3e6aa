"""The multimodal study: ``python scripts/multimodal.py obstacle|unimodal MULTIRUN_DIR``.

``obstacle MULTIRUN_DIR`` (runs of ``+experiment=multimodal``): success by policy head
and acting rule on ``point_mass_obstacle`` (mean ± 95% CI over seeds), the side of the
obstacle that the successful episodes took (pooled over seeds), the expert's own
success and side split on the same evaluation seeds, and two figures from the trained
heads of one seed: the actions each head samples at a start state beside the expert's,
and rollouts of each head (deterministic rule and sampling) drawn over the arena.

``unimodal MULTIRUN_DIR`` (runs of ``+experiment=multimodal_unimodal``): each head's
final normalized return beside the Gaussian head's, per task.

With ``--doc`` each writes its section of the results page.
"""

import argparse
import os
import sys
from pathlib import Path

import torch

from torchrl_il.analysis.multimodal import (
    load_policy,
    obstacle_rows,
    read_results,
    rollout_positions,
    side_split,
    unimodal_rows,
)
from torchrl_il.cli import fail
from torchrl_il.config import read_run_config
from torchrl_il.envs import make_env
from torchrl_il.envs.point_mass_obstacle import (
    EPISODE_STEPS,
    GOAL,
    GOAL_RADIUS,
    MASS_RADIUS,
    OBSTACLE,
    OBSTACLE_RADIUS,
)
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import make_expert
from torchrl_il.io import write_doc_section

TASK = "point_mass_obstacle"


def _pct(value: float, half: float | None = None) -> str:
    if half is None or half != half:  # NaN: one seed
        return f"{100 * value:.0f}%"
    return f"{100 * value:.0f}% ± {100 * half:.0f}"


def _share(left: int, right: int) -> str:
    total = left + right
    return f"{100 * left / total:.0f}% ({left} of {total})" if total else "-"


def expert_outcome(episodes: int, seed: int, expert_seed: int) -> tuple[float, int, int]:
    """The expert's success rate and (left, right) on the evaluation seeds."""
    env = make_env(TASK)
    expert = make_expert(TASK, action_spec=env.action_spec, action_key="action", seed=expert_seed)
    env.close()
    result = evaluate(expert, TASK, episodes=episodes, seed=seed, max_steps=EPISODE_STEPS)
    return (result.success_rate, *side_split([result.outcomes]))


def _arena(ax) -> None:
    import matplotlib.pyplot as plt

    ax.add_patch(plt.Circle(OBSTACLE, OBSTACLE_RADIUS + MASS_RADIUS, color="0.6", alpha=0.5))
    ax.add_patch(plt.Circle(OBSTACLE, OBSTACLE_RADIUS, color="0.3"))
    ax.add_patch(plt.Circle(GOAL, GOAL_RADIUS, color="tab:green", alpha=0.4))
    ax.set_xlim(-0.16, 0.28)
    ax.set_ylim(-0.2, 0.2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def figures(run_dirs: dict[str, Path], png: Path, *, episodes: int, samples: int) -> None:
    """Sampled actions at a start state, and rollouts, of each head's run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heads = list(run_dirs)
    env = make_env(TASK, seed=0)
    start = env.reset()["observation"]
    expert = make_expert(TASK, action_spec=env.action_spec, seed=0)
    env.close()
    # The expert's action at the start state on either side (its coin picks one).
    ones = torch.ones(1)
    expert_actions = torch.stack([expert.act(start, {"side": s * ones})[0] for s in (1.0, -1.0)])
    fig, axes = plt.subplots(3, len(heads), figsize=(2.6 * len(heads), 7.8), squeeze=False)
    torch.manual_seed(0)
    for col, head in enumerate(heads):
        policy = load_policy(run_dirs[head])
        drawn = _sample_actions(policy, start, samples)
        ax = axes[0, col]
        ax.scatter(drawn[:, 0], drawn[:, 1], s=3, alpha=0.3, color="tab:blue", label="head's samples")
        ax.scatter(expert_actions[:, 0], expert_actions[:, 1], s=60, marker="x", color="tab:red",
                   label="expert (either side)")
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_aspect("equal")
        ax.axhline(0, color="0.8", lw=0.5)
        ax.set_title(head)
        if col == 0:
            ax.set_ylabel("lateral action at the start")
            ax.legend(loc="lower left", fontsize=6)
        ax.set_xlabel("forward action")
        for row, rule in ((1, "deterministic"), (2, "random")):
            positions = rollout_positions(policy, TASK, episodes=episodes, seed=0, interaction=rule,
                                          max_steps=EPISODE_STEPS)
            ax = axes[row, col]
            _arena(ax)
            for path in positions:
                ax.plot(path[:, 0], path[:, 1], lw=0.7, alpha=0.7)
            if col == 0:
                ax.set_ylabel("deterministic rule" if rule == "deterministic" else "sampling")
    fig.suptitle(f"{TASK}: sampled actions at a start state (top) and {episodes} rollouts of each head")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


@torch.no_grad()
def _sample_actions(policy, observation: torch.Tensor, n: int) -> torch.Tensor:
    """``[n, act_dim]`` actions the policy samples at one observation."""
    from tensordict import TensorDict
    from tensordict.nn import InteractionType, set_interaction_type

    batch = observation.unsqueeze(0).expand(n, -1)
    with set_interaction_type(InteractionType.RANDOM):
        return policy(TensorDict({"observation": batch}, [n]))["action"]


def obstacle(args) -> str:
    sweep = read_results(args.multirun_dir)
    if sweep.missing:
        print(sweep.missing_line(), file=sys.stderr)
    runs = sweep.runs
    results = [res for _, res in runs if res["task"] == TASK]
    if not results:
        raise SystemExit(f"error: no {TASK} runs below {args.multirun_dir}")
    rows = obstacle_rows(results)
    first_dir, first = next((d, r) for d, r in runs if r["task"] == TASK)
    cfg = read_run_config(first_dir)
    episodes = first["eval"]["episodes"]
    expert_success, expert_left, expert_right = expert_outcome(episodes, cfg.eval.seed, 0)
    demos = first["data"]["demo_episodes"]
    labels = first["data"]["expert_labels"]
    lines = [
        "## Multimodal policies on point_mass_obstacle",
        "",
        "Produced by:",
        "",
        "```bash",
        "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=multimodal",
        f"python scripts/multimodal.py obstacle {args.multirun_dir} --doc {args.doc} --png {args.png}",
        "```",
        "",
        f"Every head is cloned (BC) from the same {demos} demonstrations ({labels} expert labels) "
        f"with the same hidden widths {list(cfg.policy.num_cells)} and {cfg.train.steps} gradient steps, "
        f"then evaluated on {episodes} episodes (task seeds {cfg.eval.seed}-{cfg.eval.seed + episodes - 1}) "
        "with its deterministic rule "
        "and by sampling. Deterministic rules: the Gaussian's mode; the most probable mixture component's "
        "mean (`mog`); the best of 32 samples by log-likelihood, from fixed noise (`realnvp`, "
        "`autoregressive`); a latent drawn at the episode's start, the best of 16 prior draws by the "
        "marginal likelihood of its decoded action, and held (`cvae`, `svgd`). Success: the "
        "goal reached without touching the obstacle. Success rates are mean ± 95% CI over seeds; sides "
        "are the successful episodes pooled over seeds.",
        "",
        f"The expert on the same seeds (coins from seed 0): success {_pct(expert_success)}, "
        f"left {_share(expert_left, expert_right)}.",
        "",
        "| policy | seeds | success, deterministic | success, sampling | left share, deterministic "
        "| left share, sampling | left share per seed, sampling |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        per_seed = ", ".join(_share(*s).split(" ")[0] for s in row.per_seed_sides["sample"])
        lines.append(
            f"| {row.policy} | {row.seeds} | {_pct(*row.success['deterministic'])} | "
            f"{_pct(*row.success['sample'])} | {_share(*row.sides['deterministic'])} | "
            f"{_share(*row.sides['sample'])} | {per_seed} |"
        )
    lines += ["", *_obstacle_verdicts(rows), ""]
    if args.png:
        dirs = {}
        for run_dir, res in runs:
            if res["task"] == TASK and res["seed"] == args.figure_seed:
                dirs[res["policy"]] = run_dir
        order = [r.policy for r in rows if r.policy in dirs]
        figures({h: dirs[h] for h in order}, args.png, episodes=args.figure_episodes, samples=args.samples)
        lines += [f"![sampled actions and rollouts of each head]({Path(args.png).name})", "",
                  f"Figure: the trained heads of seed {args.figure_seed}. Top: {args.samples} actions "
                  "each head samples at the start state of task seed 0 (blue), the expert's action on "
                  "either side (red crosses). Below: rollouts on task seeds "
                  f"0-{args.figure_episodes - 1} with the deterministic rule and by sampling; the grey "
                  "ring is the touching distance."]
    return "\n".join(lines)


def _obstacle_verdicts(rows) -> list[str]:
    out = []
    gauss = next((r for r in rows if r.policy == "gaussian"), None)
    if gauss is not None:
        rate = gauss.success["deterministic"][0]
        out.append(f"- gaussian, deterministic: success {_pct(rate)}; at most 40%: "
                   f"{'yes' if rate <= 0.4 else 'no'}.")
    for row in rows:
        if row.policy == "gaussian":
            continue
        rate = row.success["deterministic"][0]
        share = row.left_share("sample")
        balanced = share is not None and 0.3 <= share <= 0.7
        out.append(f"- {row.policy}: deterministic success {_pct(rate)} (at least 90%: "
                   f"{'yes' if rate >= 0.9 else 'no'}); sampling, left share of successes "
                   f"{'-' if share is None else _pct(share)} (between 30% and 70%: {'yes' if balanced else 'no'}).")
    return out


def _reevaluate_run(run_dir: Path, episodes: int) -> tuple[float, float]:
    """The returns of a run's final policy and of the uniformly random policy on its evaluation seeds.

    Kept in the run folder (``reevaluation_{episodes}.json``, next to its checkpoint) and
    read back on the next call, so regenerating a table does not evaluate again.
    """
    import json

    from torchrl_il.io import atomic_write_json
    from torchrl_il.policies import UniformRandomPolicy

    cache = run_dir / f"reevaluation_{episodes}.json"
    checkpoint = run_dir / "checkpoint.pt"
    if cache.exists() and cache.stat().st_mtime >= checkpoint.stat().st_mtime:
        saved = json.loads(cache.read_text())
        return saved["learner"], saved["random"]
    cfg = read_run_config(run_dir)
    task, first = cfg.env.name, cfg.eval.seed
    policy = load_policy(run_dir)  # first: a checkpoint that cannot be read is refused before any rollout
    env = make_env(task)
    random = evaluate(UniformRandomPolicy(env.action_spec, seed=cfg.seed), task, episodes=episodes,
                      seed=first).return_mean
    env.close()
    learner = evaluate(policy, task, episodes=episodes, seed=first).return_mean
    atomic_write_json({"learner": learner, "random": random}, cache)
    return learner, random


def _expert_return(run_dir: Path, episodes: int) -> float:
    from torchrl_il.experts import expert_options

    cfg = read_run_config(run_dir)
    env = make_env(cfg.env.name)
    expert = make_expert(cfg.env.name, cfg.expert.kind, action_spec=env.action_spec, action_key="action",
                         **expert_options(cfg.expert, seed=cfg.seed))
    env.close()
    return evaluate(expert, cfg.env.name, episodes=episodes, seed=cfg.eval.seed).return_mean


def reevaluate(runs: list, episodes: int, jobs: int = 1) -> list[dict]:
    """Each run's final policy evaluated again on ``episodes`` episodes (seeds from its
    ``eval.seed``), normalized by the expert and the random policy on the same seeds;
    ``jobs`` runs are evaluated at a time, each in its own process."""
    from concurrent.futures import ProcessPoolExecutor

    from torchrl_il.evaluation import normalized_return

    # One expert evaluation per (task, expert, evaluation seeds).
    keys_ = []
    for run_dir, _ in runs:
        cfg = read_run_config(run_dir)
        keys_.append((cfg.env.name, cfg.expert.kind, cfg.eval.seed))
    firsts = {}
    for key, (run_dir, _) in zip(keys_, runs):
        firsts.setdefault(key, run_dir)
    with ProcessPoolExecutor(max_workers=max(1, jobs), initializer=torch.set_num_threads, initargs=(1,)) as pool:
        experts = dict(zip(firsts, pool.map(_expert_return, firsts.values(), [episodes] * len(firsts))))
        returns = pool.map(_reevaluate_run, [r for r, _ in runs], [episodes] * len(runs))
        return [
            {**res, "eval": {**res["eval"], "episodes": episodes,
                             "normalized_return": normalized_return(learner, experts[key], random)}}
            for key, (_, res), (learner, random) in zip(keys_, runs, returns)
        ]


def unimodal(args) -> str:
    sweep = read_results(args.multirun_dir)
    if sweep.missing:
        print(sweep.missing_line(), file=sys.stderr)
    runs = sweep.runs
    results = reevaluate(runs, args.episodes, args.jobs) if args.episodes else [res for _, res in runs]
    rows = unimodal_rows(results)
    groups = {(r["task"], r["algo"]) for r in rows}
    # The sweeps behind the groups present, in the order the Makefile runs them.
    sweeps = {
        ("reacher_hard", "dagger"): "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=multimodal_unimodal "
        "env=reacher_hard algo.episode_steps=50 seed=0,1,2,3,4 train.grad_clip=1.0 policy.activation=gelu",
        ("cartpole_swingup", "bc_corrective"): "OMP_NUM_THREADS=1 python scripts/train.py -m "
        "+experiment=multimodal_unimodal algo=bc_corrective "
        "hydra.sweep.dir=multirun/multimodal_unimodal/cartpole_swingup_bc_corrective",
        ("cartpole_swingup", "dagger"): "OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=multimodal_unimodal",
    }
    lines = [
        "## Multimodal heads on unimodal tasks",
        "",
        "Produced by:",
        "",
        "```bash",
        *[command for group, command in sweeps.items() if group in groups],
        f"python scripts/multimodal.py unimodal {args.multirun_dir} --doc {args.doc}"
        + (f" --episodes {args.episodes} --jobs {args.jobs}" if args.episodes else ""),
        "```",
        "",
        ("" if ("cartpole_swingup", "dagger") in groups else
         "The preset's own sweep, DAgger on cartpole_swingup (`python scripts/train.py -m "
         "+experiment=multimodal_unimodal`), is not in this table; cartpole_swingup is checked with "
         "corrective BC. ")
        + "Each head inside DAgger (and, on cartpole_swingup, corrective BC): 10 rounds of 1000 expert "
        "labels, 300 gradient steps per round (warm start), 250-step collection episodes on "
        "cartpole_swingup and 50-step ones on reacher_hard; the final normalized return with the "
        "deterministic rule (mean ± 95% CI over seeds) and its ratio to the Gaussian head's with the "
        "same algorithm. Every head sees reacher's two joint angles as their cosine and sine "
        "(`backbone.angles=sincos`, set by the preset; on cartpole_swingup, whose observation already "
        "holds the pole angle's cosine and sine, the option builds the same policy as without it). "
        "On reacher_hard every head's hidden activation is GELU (`policy.activation=gelu`; ReLU, the "
        "default, on cartpole_swingup). "
        "The reacher runs rescale each gradient step to a global norm of at most 1 (`train.grad_clip=1.0`): "
        "without it, one of the five `realnvp` runs lost its fit in its last round, from near the "
        "expert's return to near the random policy's."
        + (f" Each run's final policy is evaluated again on {args.episodes} episodes (task seeds "
           f"0-{args.episodes - 1}; the runs themselves evaluated 10), normalized by the expert and the "
           "random policy on the same episodes: the 10-episode figure of one run moves by 0.1 with "
           "a single episode." if args.episodes else ""),
        "",
        "| task | algo | policy | seeds | normalized return | / gaussian |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        ratio = "-" if row["ratio"] is None else f"{row['ratio']:.2f}"
        half = "" if row["half_width"] != row["half_width"] else f" ± {row['half_width']:.3f}"
        lines.append(f"| {row['task']} | {row['algo']} | {row['policy']} | {row['seeds']} | "
                     f"{row['mean']:.3f}{half} | {ratio} |")
    lines.append("")
    for task, algo in sorted({(r["task"], r["algo"]) for r in rows}):
        group = [r for r in rows if (r["task"], r["algo"]) == (task, algo)]
        gauss = next((r for r in group if r["policy"] == "gaussian"), None)
        if gauss is None:
            continue
        low = [r["policy"] for r in group if r["policy"] != "gaussian" and r["ratio"] < 0.95]
        lines.append(f"- {task}, {algo}: gaussian {gauss['mean']:.3f} (at least 0.8: "
                     f"{'yes' if gauss['mean'] >= 0.8 else 'no'}); heads under 95% of it: "
                     f"{', '.join(low) if low else 'none'}.")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=("obstacle", "unimodal"))
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--doc", type=Path, default=None, help="write this study's section of a results page")
    parser.add_argument("--png", type=Path, default=None, help="obstacle: where the figure goes")
    parser.add_argument("--figure-seed", type=int, default=0, help="obstacle: the run seed drawn in the figure")
    parser.add_argument("--figure-episodes", type=int, default=20)
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--episodes", type=int, default=0,
                        help="unimodal: evaluate each run's final policy again on this many episodes")
    parser.add_argument("--jobs", type=int, default=1, help="unimodal: runs evaluated at a time (processes)")
    args = parser.parse_args(argv)
    if not args.multirun_dir.is_dir():
        print(f"error: {args.multirun_dir} is not a directory", file=sys.stderr)
        return 2
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    try:
        body = obstacle(args) if args.study == "obstacle" else unimodal(args)
    except (ValueError, FileNotFoundError) as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        fail(str(err))
    print(body)
    if args.doc:
        write_doc_section(args.doc, f"multimodal-{args.study}", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
