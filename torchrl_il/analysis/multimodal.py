"""The multimodal study: every policy head on the bimodal obstacle task, and on unimodal tasks.

From the ``results.json`` of a multirun over ``policy=...`` heads, for the obstacle
task: success by head and acting rule (the head's deterministic rule, and plain
sampling), and which side of the obstacle the successful episodes took; for the
unimodal tasks: the final normalized return of each head beside the Gaussian's.
Trained heads are reloaded from their run folders for the pictures: the actions each
head samples at a start state beside the expert's, and rollouts drawn over the arena.
:func:`obstacle_section` and :func:`unimodal_section` write the results page's sections.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

from torchrl_il import keys
from torchrl_il.analysis.checkpoints import load_policy_weights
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
from torchrl_il.evaluation import evaluate, normalized_return
from torchrl_il.evaluation.aggregate import confidence_interval
from torchrl_il.evaluation.evaluate import labelled_rollout
from torchrl_il.experts import expert_options, make_expert
from torchrl_il.io import CheckpointError, atomic_write_json, load_torch_file
from torchrl_il.policies import UniformRandomPolicy
from torchrl_il.objectives import build_learner
from torchrl_il.run_dir import NoRunsSelectedError, RunDir
from torchrl_il.sweeps import SweepContents, read_sweep

__all__ = [
    "HEADS",
    "TASK",
    "HeadRow",
    "ObstacleCheck",
    "expert_offset",
    "expert_outcome",
    "load_policy",
    "obstacle_checks",
    "obstacle_figure",
    "obstacle_rows",
    "start_offset",
    "start_share",
    "obstacle_section",
    "settings_section",
    "read_results",
    "reevaluate",
    "rollout_positions",
    "side_split",
    "unimodal_rows",
    "unimodal_section",
]

#: The bimodal task of the study.
TASK = "point_mass_obstacle"
#: The heads in the order the tables list them: the unimodal baseline first.
HEADS = ("gaussian", "mog", "cvae", "realnvp", "svgd", "autoregressive", "diffusion", "act")


def _order(name: str) -> tuple[int, str]:
    return (HEADS.index(name), name) if name in HEADS else (len(HEADS), name)


def side_split(outcomes: list[dict]) -> tuple[int, int]:
    """``(left, right)`` counts of the successful episodes of a list of ``eval.outcomes``."""
    left = right = 0
    for outcome in outcomes:
        for success, side in zip(outcome["success"], outcome["side"], strict=True):
            if success:
                left += side > 0
                right += side < 0
    return left, right


@dataclass
class HeadRow:
    """One head's figures on the obstacle task at one number of demonstrations, over its seeds.

    Attributes:
        policy: the head.
        seeds: how many runs.
        success: ``{rule: (mean, CI half-width)}`` of the per-seed success rate, for
            ``"deterministic"`` and ``"sample"``.
        sides: ``{rule: (left, right)}``, successful episodes pooled over seeds.
        per_seed_sides: ``{rule: [(left, right) per seed]}``.
        demos: the demonstrations the head was cloned from (``None`` where the
            results do not say).
        seed_list: the run seeds, in the order of the per-seed lists.
        per_seed_success: ``{rule: [success rate per seed]}``.
    """

    policy: str
    seeds: int
    success: dict[str, tuple[float, float]]
    sides: dict[str, tuple[int, int]]
    per_seed_sides: dict[str, list[tuple[int, int]]]
    demos: int | None = None
    seed_list: list[int] = field(default_factory=list)
    per_seed_success: dict[str, list[float]] = field(default_factory=dict)

    def left_share(self, rule: str) -> float | None:
        left, right = self.sides[rule]
        return left / (left + right) if left + right else None


_RULES = {"deterministic": "eval", "sample": "eval_sample"}
#: The claims of the study, checked on each block of this many consecutive run seeds
#: (seeds 0-4, 5-9, ...) apart.
SEED_BLOCK = 5
GAUSSIAN_AT_MOST = 0.4
MULTIMODAL_AT_LEAST = 0.9
LEFT_SHARE = (0.3, 0.7)
#: A seed whose head samples the left side with a share outside ``[ONE_SIDED, 1 - ONE_SIDED]``
#: at the start states has one side only: the block's mean share of such seeds is a count
#: of coins, not a head that holds both modes.
ONE_SIDED = 0.05


def _demos(res: dict) -> int | None:
    return res.get("data", {}).get("demo_episodes")


def obstacle_rows(results: list[dict]) -> list[HeadRow]:
    """One :class:`HeadRow` per number of demonstrations and head (runs without
    ``eval_sample`` are skipped), by demonstrations, then the heads' order."""
    by_head: dict[tuple, list[dict]] = {}
    for res in results:
        if "eval_sample" in res and res["eval"].get("outcomes"):
            by_head.setdefault((_demos(res), res["policy"]), []).append(res)
    rows = []
    for demos, policy in sorted(by_head, key=lambda k: (k[0] or 0, _order(k[1]))):
        runs = sorted(by_head[(demos, policy)], key=lambda r: r["seed"])
        success, sides, per_seed, per_seed_success = {}, {}, {}, {}
        for rule, key in _RULES.items():
            per_seed_success[rule] = [r[key]["success_rate"] for r in runs]
            success[rule] = confidence_interval(per_seed_success[rule])
            per_seed[rule] = [side_split([r[key]["outcomes"]]) for r in runs]
            sides[rule] = side_split([r[key]["outcomes"] for r in runs])
        rows.append(HeadRow(policy, len(runs), success, sides, per_seed, demos,
                            [r["seed"] for r in runs], per_seed_success))
    return rows


@dataclass
class ObstacleCheck:
    """The study's three claims on one number of demonstrations and one block of seeds.

    Attributes:
        demos: the demonstrations.
        seeds: ``(first, last)`` run seed of the block.
        gaussian: the Gaussian head's mean deterministic success (``None``: not run).
        multimodal: ``{head: mean deterministic success}`` of the other heads.
        runs: ``{head: seeds run}``; a block with fewer than ``SEED_BLOCK`` is incomplete.
        seed_shares: ``{head: [left share of its sampled actions at the start states, per
            seed]}`` (:func:`start_share`; ``None`` where not measured) of the other heads:
            the weight the head gives the left mode where the expert's coin gives it one
            half. :attr:`shares` is their mean over the block.

    The balance claim is judged on the sampled actions at the decision, not on the
    sides of the sampled episodes that succeed: an episode that samples afresh at
    every step is steered by the drift of its early draws, so a head whose modes
    weigh 60 and 40 passes the obstacle on its heavier side in nearly every sampled
    episode, and the pooled sides of five such seeds are a count of five coins.
    """

    demos: int | None
    seeds: tuple[int, int]
    gaussian: float | None
    multimodal: dict[str, float]
    runs: dict[str, int]
    seed_shares: dict[str, list[float | None]] = field(default_factory=dict)

    @property
    def shares(self) -> dict[str, float | None]:
        """``{head: mean left share at the start over the block's seeds}``; ``None`` where a
        seed's share was not measured."""
        return {h: None if not v or None in v else sum(v) / len(v) for h, v in self.seed_shares.items()}

    @property
    def gaussian_fails(self) -> bool:
        return self.gaussian is not None and self.gaussian <= GAUSSIAN_AT_MOST

    @property
    def below(self) -> list[str]:
        """The multimodal heads under the success threshold."""
        return [h for h, rate in self.multimodal.items() if rate < MULTIMODAL_AT_LEAST]

    @property
    def unbalanced(self) -> list[str]:
        """The multimodal heads whose sampled successes are not split within ``LEFT_SHARE``."""
        low, high = LEFT_SHARE
        return [h for h, share in self.shares.items() if share is None or not low <= share <= high]

    @property
    def one_sided(self) -> list[str]:
        """The multimodal heads that sample one side only (a left share at the start under
        ``ONE_SIDED`` or over ``1 - ONE_SIDED``) on some seed of the block, whatever their mean."""
        return [h for h, shares in self.seed_shares.items() if _one_sided_seeds(shares)]

    def head_holds(self, head: str) -> bool:
        """One multimodal head's own claims on the block: its success and its balance."""
        return self.runs.get(head) == SEED_BLOCK and head in self.multimodal and head not in self.below \
            and head not in self.unbalanced and head not in self.one_sided

    @property
    def complete(self) -> bool:
        return bool(self.runs) and all(n == SEED_BLOCK for n in self.runs.values())

    @property
    def holds(self) -> bool:
        """The claims on the heads run: the Gaussian's where it is among them (a table of some
        multimodal heads beside the study's judges theirs)."""
        return self.complete and (self.gaussian is None or self.gaussian_fails) and bool(self.multimodal) \
            and not self.below and not self.unbalanced and not self.one_sided


def obstacle_checks(results: list[dict],
                    start_shares: dict[tuple[int | None, str, int], float] | None = None) -> list[ObstacleCheck]:
    """The claims checked per number of demonstrations and per block of ``SEED_BLOCK`` seeds.

    Args:
        results: the runs' ``results.json``.
        start_shares: ``{(demonstrations, head, seed): start_share}`` (:func:`start_share`);
            a head without a share for every seed of a block fails the balance claim there.
    """
    start_shares = start_shares or {}
    blocks: dict[tuple, list[dict]] = {}
    for res in results:
        blocks.setdefault((_demos(res), res["seed"] // SEED_BLOCK), []).append(res)
    checks = []
    for demos, block in sorted(blocks, key=lambda k: (k[0] or 0, k[1])):
        rows = obstacle_rows(blocks[(demos, block)])
        gauss = next((r for r in rows if r.policy == "gaussian"), None)
        others = [r for r in rows if r.policy != "gaussian"]
        checks.append(ObstacleCheck(
            demos, (block * SEED_BLOCK, block * SEED_BLOCK + SEED_BLOCK - 1),
            gauss.success["deterministic"][0] if gauss else None,
            {r.policy: r.success["deterministic"][0] for r in others},
            {r.policy: r.seeds for r in rows},
            {r.policy: [start_shares.get((demos, r.policy, seed)) for seed in r.seed_list] for r in others}))
    return checks


def _one_sided_seeds(shares: list[float | None]) -> int:
    """How many of a head's seeds sample one side only at the start (see ``ONE_SIDED``)."""
    return sum(v is not None and not ONE_SIDED <= v <= 1 - ONE_SIDED for v in shares)


def unimodal_rows(results: list[dict]) -> list[dict]:
    """Per task, algorithm and head: final normalized return (mean, CI), seeds, the ratio to
    the Gaussian head's on the same task and algorithm, and the expert's work per run (mean
    over seeds; ``None`` where the results do not say): ``"labels"``, the states labelled,
    and ``"actions"``, the expert actions computed (a chunked head's labels cost up to ``k``)."""
    groups: dict[tuple[str, str, str], list[float]] = {}
    work: dict[tuple[str, str, str], list[tuple[int, int]]] = {}
    for res in results:
        key = (res["task"], res["algo"], res["policy"])
        groups.setdefault(key, []).append(res["eval"]["normalized_return"])
        data = res.get("data") or {}
        if "expert_labels" in data:
            work.setdefault(key, []).append((data["expert_labels"], data.get("expert_actions", data["expert_labels"])))
    rows = []
    for task, algo in sorted({(t, a) for t, a, _ in groups}):
        base = groups.get((task, algo, "gaussian"))
        base_mean = confidence_interval(base)[0] if base else None
        for policy in sorted((p for t, a, p in groups if (t, a) == (task, algo)), key=_order):
            values = groups[(task, algo, policy)]
            mean, half = confidence_interval(values)
            spent = work.get((task, algo, policy), [])
            labels = sum(n for n, _ in spent) / len(spent) if spent else None
            actions = sum(a for _, a in spent) / len(spent) if spent else None
            rows.append({"task": task, "algo": algo, "policy": policy, "mean": mean, "half_width": half,
                         "seeds": len(values), "ratio": mean / base_mean if base_mean else None,
                         "labels": labels, "actions": actions})
    return rows


def load_policy(run_dir: str | Path):
    """The trained policy of a run folder (its Hydra config and ``checkpoint.pt``), in eval mode.

    The config is checked before the policy is built (:func:`torchrl_il.config.read_run_config`)
    and the checkpoint is read as weights only, so nothing in the folder can run code.

    Raises:
        ConfigError: the run's config is unreadable or names a refused ``_target_``.
        CheckpointError: ``checkpoint.pt`` is missing, unsafe, corrupt or not this policy's.
    """
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    path = RunDir(run_dir).checkpoint_file
    state = load_torch_file(path, what="checkpoint")
    if not isinstance(state, dict) or "policy" not in state:
        raise CheckpointError(f"checkpoint {path} has no 'policy' entry: it is not a BC checkpoint")
    env = make_env(cfg.env.name)
    policy, _ = build_learner(cfg, env.observation_spec[keys.OBSERVATION], env.action_spec)
    env.close()
    load_policy_weights(policy, path, state["policy"], what="checkpoint")
    return policy.eval()


def rollout_positions(policy, task: str, *, episodes: int, seed: int, interaction: str,
                      max_steps: int) -> torch.Tensor:
    """``[episodes, T, 2]`` positions (the first two observation columns) of the policy's episodes."""
    data, _ = labelled_rollout(policy, task, episodes=episodes, seed=seed, max_steps=max_steps,
                               interaction=interaction)
    first = data.get(keys.OBSERVATION)[:, :1, :2]
    return torch.cat([first, data.get((keys.NEXT, keys.OBSERVATION))[..., :2]], 1)


def read_results(multirun_dir: str | Path) -> SweepContents:
    """The completed runs ``(run folder, results)`` below a folder, and the jobs without results.

    Raises:
        NoFinishedRunError: no run below the folder completed.
    """
    return read_sweep(multirun_dir)


# -- the results page's sections -------------------------------------------------------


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


def obstacle_figure(run_dirs: dict[str, Path], png: Path, *, episodes: int, samples: int) -> None:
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
    batch = observation.unsqueeze(0).expand(n, -1)
    with set_interaction_type(InteractionType.RANDOM):
        return policy(TensorDict({"observation": batch}, [n]))["action"]


def _offset(policy, steps: int) -> float:
    positions = rollout_positions(policy, TASK, episodes=1, seed=0, interaction="deterministic",
                                  max_steps=steps)
    return abs(float(positions[0, steps, 1]) - OBSTACLE[1])


def start_offset(run_dir: str | Path, steps: int = 20) -> float:
    """How far off the axis (m) a run's head has moved the mass after ``steps`` steps.

    One episode from task seed 0's start state, by the head's deterministic rule: the
    distance ``|y|`` of the mass from the line through the start and the obstacle. A
    rule that averages the two sides stays near the axis and runs into the obstacle;
    :func:`expert_offset` is the expert's, once its coin has picked a side.
    """
    return _offset(load_policy(run_dir), steps)


@torch.no_grad()
def start_share(run_dir: str | Path, *, samples: int = 200, seed: int = 0) -> float:
    """The left share of the actions a run's head samples at its evaluation start states.

    At every start state of the run's final evaluation (task seeds ``eval.seed`` to
    ``eval.seed + eval.episodes - 1``) the head draws ``samples`` actions (plain
    sampling, ``torch`` seeded with ``seed``); the share of them that push the mass to
    the left (``y > 0``), averaged over the start states. The expert decides there by
    a fair coin: one half.
    """
    return _start_share(load_policy(run_dir), read_run_config(run_dir), samples, seed)


def _start_share(policy, cfg, samples: int, seed: int = 0) -> float:
    env = make_env(TASK, seed=int(cfg.eval.seed), num_envs=int(cfg.eval.episodes))
    starts = env.reset()[keys.OBSERVATION]
    env.close()
    torch.manual_seed(seed)
    shares = [(_sample_actions(policy, start, samples)[:, 1] > 0).float().mean() for start in starts]
    return float(torch.stack(shares).mean())


def expert_offset(steps: int = 20, expert_seed: int = 0) -> float:
    """:func:`start_offset` of the expert (its coins from ``expert_seed``)."""
    env = make_env(TASK)
    expert = make_expert(TASK, action_spec=env.action_spec, action_key="action", seed=expert_seed)
    env.close()
    return _offset(expert, steps)


def _per_seed(values, fmt) -> str:
    return ", ".join(fmt(v) for v in values)


def obstacle_section(sweep: SweepContents, *, doc: Path | None = None, png: Path | None = None,
                     figure_seed: int = 0, figure_demos: int | None = None, figure_episodes: int = 20,
                     samples: int = 500, offset_steps: int = 20, share_samples: int = 200,
                     section: str | None = None) -> str:
    """The results page's section on ``point_mass_obstacle`` (runs of ``+experiment=multimodal``).

    Per number of demonstrations and head: success by acting rule (mean ± 95% CI over
    seeds, and per seed), the side of the obstacle the successful episodes took, and
    how far off the axis the deterministic rule has moved the mass after
    ``offset_steps`` steps (:func:`start_offset`); the expert's own success and side
    split on the same evaluation seeds; the study's claims checked per number of
    demonstrations on each block of ``SEED_BLOCK`` seeds apart (:func:`obstacle_checks`, the
    balance claim on :func:`start_share`);
    and with ``png`` the figure of :func:`obstacle_figure` drawn from the heads of run
    seed ``figure_seed`` at ``figure_demos`` demonstrations (the most in the sweep when
    ``None``).

    Args:
        sweep: the runs (:func:`torchrl_il.sweeps.read_sweep`); its ``root`` is named in the section.
        doc: the results page the section's command line names.
        png: where the figure goes (none drawn when ``None``).
        figure_seed: the run seed whose heads the figure draws.
        figure_demos: the number of demonstrations of the runs the figure draws.
        figure_episodes: rollouts drawn per head and acting rule.
        samples: actions sampled at the start state per head.
        offset_steps: the step at which the offset from the axis is measured.
        share_samples: actions sampled per start state for :func:`start_share`.
        section: the section's name on the page where it is not ``multimodal-obstacle`` (named in
            the command line the section quotes).

    Returns:
        The markdown section.

    Raises:
        NoRunsSelectedError: no ``point_mass_obstacle`` run in ``sweep``.
        ConfigError, CheckpointError: a run's config or checkpoint is refused.
    """
    runs = [(d, r) for d, r in sweep.runs if r["task"] == TASK]
    if not runs:
        raise NoRunsSelectedError(f"no {TASK} runs below {sweep.root}")
    results = [res for _, res in runs]
    rows = obstacle_rows(results)
    offsets, shares = {}, {}
    for run_dir, res in runs:
        if "eval_sample" in res:  # each trained head loaded once, for both measures
            key, policy = (_demos(res), res["policy"], res["seed"]), load_policy(run_dir)
            offsets[key] = _offset(policy, offset_steps)
            shares[key] = _start_share(policy, read_run_config(run_dir), share_samples)
    checks = obstacle_checks(results, shares)
    first_dir, first = runs[0]
    cfg = read_run_config(first_dir)
    episodes = first["eval"]["episodes"]
    expert_success, expert_left, expert_right = expert_outcome(episodes, cfg.eval.seed, 0)
    counts = sorted({r.demos for r in rows if r.demos is not None})
    labels = {_demos(r): r["data"]["expert_labels"] for r in results if "data" in r}
    demo_text = " and ".join(f"{n} ({labels[n]} expert labels)" for n in counts) or "the same"
    rates, steps, widths = (_by_head(results, key) for key in ("train.lr", "train.steps", "policy.num_cells"))
    rate_text = "" if len(rates) < 2 else f" (learning rates: {_per_head(rates)})"
    steps_text = f"{cfg.train.steps} gradient steps" if len(steps) < 2 else f"gradient steps ({_per_head(steps)})"
    width_text = f"the same hidden widths {list(cfg.policy.num_cells)}" if len(widths) < 2 else \
        f"hidden widths ({_per_head(widths)})"
    if any(res["policy"] == "act" for res in results):
        width_text += " (`act`'s transformer has a width of its own, `policy.hidden_dim`)"
    preset = _preset_of(RunDir(first_dir))
    heads = sorted({r.policy for r in rows}, key=_order)
    lines = [
        "## Multimodal policies on point_mass_obstacle" + ("" if preset == "multimodal" else f": {', '.join(heads)}"),
        "",
        "Produced by:",
        "",
        "```bash",
        f"OMP_NUM_THREADS=1 python scripts/train.py -m +experiment={preset}",
        f"python scripts/multimodal.py obstacle {sweep.root}" + (f" --doc {doc}" if doc else "")
        + (f" --png {png}" if png else "") + (f" --section {section}" if section else ""),
        "```",
        "",
        f"Every head is cloned (BC) from the same demonstrations, {demo_text}, with {width_text} "
        f"and {steps_text}{rate_text}, "
        f"then evaluated on {episodes} episodes (task seeds {cfg.eval.seed}-{cfg.eval.seed + episodes - 1}) "
        "with its deterministic rule "
        "and by sampling. Deterministic rules: the Gaussian's mode; the most probable mixture component's "
        "mean (`mog`); the best of 32 samples by log-likelihood, from fixed noise (`realnvp`, "
        "`autoregressive`); a latent drawn at the episode's start, the best of 16 prior draws by the "
        "marginal likelihood of its decoded action, and held (`cvae`, `svgd`); a noise drawn at the "
        "episode's start and held, denoised by DDIM (`diffusion`); the chunk decoded from the prior's "
        "mean style latent (`act`). Success: the "
        "goal reached without touching the obstacle. Success rates are mean ± 95% CI over seeds; sides "
        "are the successful episodes pooled over seeds. The offset is how far the deterministic rule "
        f"has moved the mass off the axis after {offset_steps} steps from task seed 0's start, per seed "
        "(in mm): a rule that averages the two sides stays near the axis and touches the obstacle. "
        f"The left share at the start is the share of {share_samples} actions the head samples at each "
        "evaluation start state that push the mass to the left, averaged over the start states (the "
        "expert's coin: 50%); the balance claim is judged on it. The sides of the successful sampled "
        "episodes are shown beside it but judge nothing: an episode that samples afresh at every step is "
        "steered by the drift of its early draws, so a head whose modes weigh 60 and 40 passes on its "
        "heavier side in nearly every sampled episode, and five such seeds pooled are a count of five coins.",
        "",
        f"The expert on the same seeds (coins from seed 0): success {_pct(expert_success)}, "
        f"left {_share(expert_left, expert_right)}; its offset after {offset_steps} steps "
        f"{1000 * expert_offset(offset_steps):.0f} mm.",
        "",
        "| demonstrations | policy | seeds | success, deterministic | success, sampling | "
        "success per seed, deterministic | offset per seed (mm) | left share at the start, per seed | "
        "left share, deterministic | left share, sampling |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        per_seed = _per_seed(row.per_seed_success["deterministic"], lambda v: f"{100 * v:.0f}")
        offset = _per_seed([offsets[(row.demos, row.policy, s)] for s in row.seed_list],
                           lambda v: f"{1000 * v:.0f}")
        start = _per_seed([shares[(row.demos, row.policy, s)] for s in row.seed_list],
                          lambda v: f"{100 * v:.0f}")
        lines.append(
            f"| {row.demos if row.demos is not None else '-'} | {row.policy} | {row.seeds} | "
            f"{_pct(*row.success['deterministic'])} | {_pct(*row.success['sample'])} | {per_seed} | "
            f"{offset} | {start} | {_share(*row.sides['deterministic'])} | {_share(*row.sides['sample'])} |"
        )
    lines += ["", *_obstacle_verdicts(checks), ""]
    if png:
        figure_demos = figure_demos if figure_demos is not None else (counts[-1] if counts else None)
        dirs = {}
        for run_dir, res in runs:
            if res["seed"] == figure_seed and _demos(res) == figure_demos:
                dirs[res["policy"]] = run_dir
        order = [r.policy for r in rows if r.policy in dirs and r.demos == figure_demos]
        obstacle_figure({h: dirs[h] for h in order}, png, episodes=figure_episodes, samples=samples)
        cloned = f" cloned from {figure_demos} demonstrations" if figure_demos is not None else ""
        lines += [f"![sampled actions and rollouts of each head]({Path(png).name})", "",
                  f"Figure: the trained heads of seed {figure_seed}{cloned}. Top: {samples} actions "
                  "each head samples at the start state of task seed 0 (blue), the expert's action on "
                  "either side (red crosses). Below: rollouts on task seeds "
                  f"0-{figure_episodes - 1} with the deterministic rule and by sampling; the grey "
                  "ring is the touching distance."]
    return "\n".join(lines)


def _by_head(results: list[dict], key: str) -> dict[str, set[str]]:
    """``{value: heads}`` of one entry of the runs' configs (``train.lr``, ``policy.num_cells``)."""
    out: dict[str, set[str]] = {}
    for res in results:
        node: Any = res.get("config", {})
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is not None:
            out.setdefault(f"{node:g}" if isinstance(node, float) else str(node), set()).add(res["policy"])
    return out


def _per_head(values: dict[str, set[str]]) -> str:
    """``"3000 for gaussian, mog; 6000 for diffusion"``."""
    def number_first(item: tuple[str, set[str]]) -> tuple[float, str]:
        try:
            return float(item[0]), item[0]
        except ValueError:
            return float("inf"), item[0]

    return "; ".join(f"{v} for {', '.join(sorted(h, key=_order))}" for v, h in sorted(values.items(), key=number_first))


def _preset_of(run: RunDir, default: str = "multimodal") -> str:
    """The ``+experiment=`` preset a run was launched with (``default`` when none is named)."""
    for override in run.overrides or []:
        if override.startswith(("+experiment=", "experiment=")):
            return override.split("=", 1)[1]
    return default


def _names(heads: list[str]) -> str:
    return ", ".join(heads) if heads else "none"


def _obstacle_verdicts(checks: list[ObstacleCheck]) -> list[str]:
    """The claims per number of demonstrations and block of seeds: a table, then one line."""
    low, high = LEFT_SHARE
    out = [f"The claims, on each block of {SEED_BLOCK} seeds apart: the Gaussian's deterministic "
           f"success at most {100 * GAUSSIAN_AT_MOST:.0f}%, every multimodal head's at least "
           f"{100 * MULTIMODAL_AT_LEAST:.0f}%, and each multimodal head's left share at the start "
           f"(mean over the block's seeds) {100 * low:.0f}-{100 * high:.0f}%, with both sides sampled "
           f"on every seed (a seed's left share at the start within {100 * ONE_SIDED:.0f}-"
           f"{100 * (1 - ONE_SIDED):.0f}%: a head that samples one side only on each seed holds one mode, "
           "and its mean over seeds counts coins).", "",
           "| demonstrations | seeds | gaussian, deterministic | heads under "
           f"{100 * MULTIMODAL_AT_LEAST:.0f}% | heads off {100 * low:.0f}-{100 * high:.0f}% left "
           "at the start | heads sampling one side on a seed | the claims hold |",
           "|---|---|---|---|---|---|---|"]
    for check in checks:
        gauss = "-" if check.gaussian is None else \
            f"{_pct(check.gaussian)} ({'yes' if check.gaussian_fails else 'no'})"
        below = _names([f"{h} ({_pct(check.multimodal[h])})" for h in check.below])
        unbalanced = _names([f"{h} ({'-' if check.shares[h] is None else _pct(check.shares[h])})"
                             for h in check.unbalanced])
        one_sided = _names([f"{h} ({_one_sided_seeds(check.seed_shares[h])} of {len(check.seed_shares[h])})"
                            for h in check.one_sided])
        verdict = "yes" if check.holds else ("no" if check.complete else "incomplete")
        first, last = check.seeds
        out.append(f"| {check.demos if check.demos is not None else '-'} | {first}-{last} | {gauss} | "
                   f"{below} | {unbalanced} | {one_sided} | {verdict} |")
    if all(c.gaussian is None for c in checks):
        out += ["", "- The Gaussian head is not among these runs: its claim is judged in the study's table."]
    heads = sorted({h for c in checks for h in c.multimodal}, key=_order)
    if len(heads) > 1:
        out += ["", "- Each head's own claims (success and balance), by the blocks where they hold: "
                + "; ".join(f"{h} {sum(c.head_holds(h) for c in checks)} of {len(checks)}" for h in heads) + "."]
    holding = [f"{c.demos} demonstrations, seeds {c.seeds[0]}-{c.seeds[1]}" for c in checks if c.holds]
    failing = [f"{c.demos} demonstrations, seeds {c.seeds[0]}-{c.seeds[1]}" for c in checks if not c.holds]
    out += ["", f"- The claims hold on: {'; '.join(holding) or 'none'}. They do not on: "
                f"{'; '.join(failing) or 'none'}."]
    return out


def _reevaluate_run(run_dir: Path, episodes: int) -> tuple[float, float]:
    """The returns of a run's final policy and of the uniformly random policy on its evaluation seeds.

    Kept in the run folder (``reevaluation_{episodes}.json``, next to its checkpoint) and
    read back on the next call, so regenerating a table does not evaluate again.
    """
    cache = run_dir / f"reevaluation_{episodes}.json"
    checkpoint = RunDir(run_dir).checkpoint_file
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


def _unimodal_settings(results: list[dict]) -> str:
    """What the runs behind the unimodal table did, read from their configs (not assumed)."""
    per_task: dict[str, set[tuple]] = {}
    shared: set[tuple] = set()
    for res in results:
        cfg = res.get("config") or {}
        algo, train, policy = cfg.get("algo", {}), cfg.get("train", {}), cfg.get("policy", {})
        shared.add((algo.get("rounds"), algo.get("warm_start"), train.get("lr_schedule")))
        per_task.setdefault(res["task"], set()).add(
            (algo.get("episode_steps"), (cfg.get("backbone") or {}).get("angles"), policy.get("activation"),
             train.get("grad_clip")))
    labels = _by_head(results, "algo.labels_per_round")
    steps = _by_head(results, "algo.steps_per_round")
    chunks = {chunk: heads for chunk, heads in _by_head(results, "policy.chunk").items() if chunk != "1"}
    if len(shared) != 1 or next(iter(shared))[0] is None or not labels or not steps:
        budget = "Each head inside the algorithm of its row, with each run's own budget"
    else:
        rounds, warm, schedule = next(iter(shared))
        label_text = f"{next(iter(labels))} expert labels" if len(labels) == 1 else \
            f"expert labels ({_per_head(labels)}, per task and algorithm as the commands above give them)"
        steps_text = f"{next(iter(steps))} gradient steps" if len(steps) == 1 else \
            f"gradient steps ({_per_head(steps)}, per task and algorithm as the commands above give them)"
        budget = (f"Each head inside the algorithm of its row: {rounds} rounds of {label_text}, "
                  f"{steps_text} per round ({'warm start' if warm else 'trained from scratch'}, "
                  f"learning-rate schedule `{schedule}`)")
        if chunks:
            budget += (f"; chunks of {_per_head(chunks)} wherever the algorithm labels the steps that "
                       "follow a state (each labelled state then costs that many expert actions computed)")
    tasks = []
    for task, settings in sorted(per_task.items()):
        if len(settings) != 1:
            tasks.append(f"on {task} the runs' settings differ")
            continue
        steps, angles, activation, clip = next(iter(settings))
        if steps is None:
            continue
        clip_text = "no gradient clipping" if not clip else f"gradients clipped to a global norm of {clip}"
        tasks.append(f"on {task} {steps}-step collection episodes, angles `{angles}`, {activation} "
                     f"activations, {clip_text}")
    return (budget + ("; " + "; ".join(tasks) if tasks else "") + ": the library's defaults apart from the "
            "preset's budget. The final normalized return with the deterministic rule (mean ± 95% CI over "
            "seeds) and its ratio to the Gaussian head's with the same algorithm.")



def settings_section(sweeps: dict[str, SweepContents], *, doc: Path | None = None, root: Path | None = None,
                     share_samples: int = 200, section: str | None = None) -> str:
    """A table comparing sweeps of ``+experiment=multimodal`` that differ in one setting.

    One row per setting (the name of its sweep folder), number of demonstrations and
    head: deterministic success (mean ± 95% CI over seeds, and per seed), the left
    share at the start (:func:`start_share`, mean over seeds) and the validation loss
    (mean over seeds). Used to choose a head's defaults on seeds the study does not use.

    Args:
        sweeps: ``{setting: runs}``, in the order of the table.
        doc: the page the section's command line names.
        root: the folder that holds the sweeps, named in the section.
        share_samples: actions sampled per start state for :func:`start_share`.
        section: the section's name on the page where it is not ``multimodal-settings`` (named in
            the command line, and the heads compared in the title).

    Raises:
        NoRunsSelectedError: no ``point_mass_obstacle`` run in any sweep.
    """
    heads: set[str] = set()
    lines = ["| setting | demonstrations | policy | seeds | success, deterministic | per seed | "
             "left share at the start | per seed | validation loss |", "|---|---|---|---|---|---|---|---|---|"]
    found = False
    for setting, sweep in sweeps.items():
        runs = [(d, r) for d, r in sweep.runs if r["task"] == TASK and "eval_sample" in r]
        found = found or bool(runs)
        heads.update(r["policy"] for _, r in runs)
        dirs = {(_demos(r), r["policy"], r["seed"]): d for d, r in runs}
        losses = {(_demos(r), r["policy"], r["seed"]): r["eval"].get("val_loss") for _, r in runs}
        for row in obstacle_rows([r for _, r in runs]):
            keys_ = [(row.demos, row.policy, seed) for seed in row.seed_list]
            seed_shares = [start_share(dirs[k], samples=share_samples) for k in keys_]
            share = sum(seed_shares) / len(seed_shares)
            loss = [losses[k] for k in keys_ if losses[k] is not None]
            per_seed = _per_seed(row.per_seed_success["deterministic"], lambda v: f"{100 * v:.0f}")
            loss_text = f"{sum(loss) / len(loss):.2f}" if loss else "-"
            lines.append(f"| {setting} | {row.demos if row.demos is not None else '-'} | {row.policy} | "
                         f"{row.seeds} ({row.seed_list[0]}-{row.seed_list[-1]}) | "
                         f"{_pct(*row.success['deterministic'])} | {per_seed} | {_pct(share)} | "
                         f"{_per_seed(seed_shares, lambda v: f'{100 * v:.0f}')} | {loss_text} |")
    if not found:
        raise NoRunsSelectedError(f"no {TASK} runs in {', '.join(str(s.root) for s in sweeps.values())}")
    where = root if root is not None else "MULTIRUN_DIR"
    title = "## A head's settings on point_mass_obstacle" + (
        f": {', '.join(sorted(heads, key=_order))}" if section else "")
    head = [title, "", "Produced by:", "", "```bash",
            f"python scripts/multimodal.py settings {where}" + (f" --doc {doc}" if doc else "")
            + (f" --section {section}" if section else ""), "```", "",
            f"Each setting is a sweep folder below `{where}` (its name is the setting). Success is "
            "the deterministic rule's, mean ± 95% CI (t) over seeds; the left share at the start is "
            f"the share of {share_samples} sampled actions per evaluation start state that push the mass "
            "to the left (the expert's coin: 50%), mean over seeds and per seed (a seed at 0% or 100% "
            "samples one side only); the validation loss is the head's "
            "own loss on held-out demonstrations (the negative log-likelihood where the head has one, "
            "the denoising loss for `diffusion`), mean over seeds.", ""]
    return "\n".join(head + lines)


#: The sweeps behind each preset's unimodal table, per (task, algorithm), in the order the
#: Makefile runs them.
UNIMODAL_SWEEPS = {
    "multimodal_unimodal": {
        ("reacher_hard", "dagger"): ["-m +experiment=multimodal_unimodal env=reacher_hard"],
        ("cartpole_swingup", "bc_corrective"): [
            "-m +experiment=multimodal_unimodal algo=bc_corrective "
            "hydra.sweep.dir=multirun/multimodal_unimodal/cartpole_swingup_bc_corrective"],
        ("cartpole_swingup", "dagger"): ["-m +experiment=multimodal_unimodal"],
    },
    "multimodal_unimodal_diffusion_act": {
        ("reacher_hard", "dagger"): [
            "-m +experiment=multimodal_unimodal_diffusion_act env=reacher_hard",
            "-m +experiment=multimodal_unimodal_diffusion_act env=reacher_hard policy=diffusion "
            "algo.steps_per_round=1200",
            "-m +experiment=multimodal_unimodal_diffusion_act env=reacher_hard policy=act "
            "algo.labels_per_round=150"],
        ("cartpole_swingup", "bc_corrective"): [
            "-m +experiment=multimodal_unimodal_diffusion_act algo=bc_corrective "
            "hydra.sweep.dir=multirun/multimodal_unimodal_diffusion_act/cartpole_swingup_bc_corrective",
            "-m +experiment=multimodal_unimodal_diffusion_act algo=bc_corrective policy=diffusion "
            "algo.steps_per_round=1200 "
            "hydra.sweep.dir=multirun/multimodal_unimodal_diffusion_act/cartpole_swingup_bc_corrective",
            "-m +experiment=multimodal_unimodal_diffusion_act algo=bc_corrective policy=act policy.chunk=1 "
            "hydra.sweep.dir=multirun/multimodal_unimodal_diffusion_act/cartpole_swingup_bc_corrective"],
    },
}


def unimodal_section(sweep: SweepContents, *, doc: Path | None = None, episodes: int = 0, jobs: int = 1,
                     section: str | None = None) -> str:
    """The results page's section on unimodal tasks (runs of ``+experiment=multimodal_unimodal``,
    or of another preset of :data:`UNIMODAL_SWEEPS`).

    Each head's final normalized return beside the Gaussian head's, per task and
    algorithm; with ``episodes``, each run's final policy evaluated again first
    (:func:`reevaluate`, ``jobs`` runs at a time).

    Args:
        sweep: the runs.
        doc: the page the section's command line names.
        episodes: evaluate each run's final policy again on this many episodes (0: no).
        jobs: runs evaluated at a time.
        section: the section's name on the page where it is not ``multimodal-unimodal`` (named in
            the command line, and the heads in the title).

    Returns:
        The markdown section.
    """
    runs = sweep.runs
    results = reevaluate(runs, episodes, jobs) if episodes else [res for _, res in runs]
    run_episodes = sorted({res["eval"].get("episodes") for _, res in runs} - {None})
    rows = unimodal_rows(results)
    groups = {(r["task"], r["algo"]) for r in rows}
    preset = _preset_of(RunDir(runs[0][0]), "multimodal_unimodal") if runs else "multimodal_unimodal"
    sweeps = UNIMODAL_SWEEPS.get(preset, UNIMODAL_SWEEPS["multimodal_unimodal"])
    heads = sorted({r["policy"] for r in rows}, key=_order)
    lines = [
        "## Multimodal heads on unimodal tasks" + (f": {', '.join(h for h in heads if h != 'gaussian')}"
                                                   if section else ""),
        "",
        "Produced by:",
        "",
        "```bash",
        *[f"OMP_NUM_THREADS=1 python scripts/train.py {command}"
          for group, commands in sweeps.items() if group in groups for command in commands],
        f"python scripts/multimodal.py unimodal {sweep.root} --doc {doc}"
        + (f" --episodes {episodes} --jobs {jobs}" if episodes else "") + (f" --section {section}" if section else ""),
        "```",
        "",
        ("" if ("cartpole_swingup", "dagger") in groups else
         f"The preset's own sweep, DAgger on cartpole_swingup (`python scripts/train.py -m "
         f"+experiment={preset}`), is not in this table; cartpole_swingup is checked with "
         "corrective BC. ")
        + _unimodal_settings(results)
        + (f" Each run's final policy is evaluated again on {episodes} episodes (task seeds "
           f"0-{episodes - 1}; the runs themselves evaluated "
           f"{', '.join(map(str, run_episodes)) or 'their own number'}), normalized by the expert and the "
           "random policy on the same episodes." if episodes else ""),
        "",
        "| task | algo | policy | seeds | normalized return | / gaussian | labelled states | expert actions |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        ratio = "-" if row["ratio"] is None else f"{row['ratio']:.2f}"
        half = "" if row["half_width"] != row["half_width"] else f" ± {row['half_width']:.3f}"
        labels, actions = ("-" if row[k] is None else f"{row[k]:,.0f}" for k in ("labels", "actions"))
        lines.append(f"| {row['task']} | {row['algo']} | {row['policy']} | {row['seeds']} | "
                     f"{row['mean']:.3f}{half} | {ratio} | {labels} | {actions} |")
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
