"""The multimodal study: every policy head on the bimodal obstacle task, and on unimodal tasks.

From the ``results.json`` of a multirun over ``policy=...`` heads, for the obstacle
task: success by head and acting rule (the head's deterministic rule, and plain
sampling), and which side of the obstacle the successful episodes took; for the
unimodal tasks: the final normalized return of each head beside the Gaussian's.
Trained heads are reloaded from their run folders for the pictures: the actions each
head samples at a start state beside the expert's, and rollouts drawn over the arena.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from torchrl_il import keys
from torchrl_il.analysis.checkpoints import load_policy_weights
from torchrl_il.config import read_run_config
from torchrl_il.io import CheckpointError, load_torch_file
from torchrl_il.policies.backbones import policy_from_config
from torchrl_il.sweeps import SweepContents, read_sweep
from torchrl_il.envs import make_env
from torchrl_il.evaluation.aggregate import confidence_interval
from torchrl_il.evaluation.evaluate import labelled_rollout

__all__ = [
    "HEADS",
    "HeadRow",
    "load_policy",
    "obstacle_rows",
    "rollout_positions",
    "side_split",
    "unimodal_rows",
]

#: The heads in the order the tables list them: the unimodal baseline first.
HEADS = ("gaussian", "mog", "cvae", "realnvp", "svgd", "autoregressive")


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
    """One head's figures on the obstacle task, over its seeds.

    Attributes:
        policy: the head.
        seeds: how many runs.
        success: ``{rule: (mean, CI half-width)}`` of the per-seed success rate, for
            ``"deterministic"`` and ``"sample"``.
        sides: ``{rule: (left, right)}``, successful episodes pooled over seeds.
        per_seed_sides: ``{rule: [(left, right) per seed]}``.
    """

    policy: str
    seeds: int
    success: dict[str, tuple[float, float]]
    sides: dict[str, tuple[int, int]]
    per_seed_sides: dict[str, list[tuple[int, int]]]

    def left_share(self, rule: str) -> float | None:
        left, right = self.sides[rule]
        return left / (left + right) if left + right else None


_RULES = {"deterministic": "eval", "sample": "eval_sample"}


def obstacle_rows(results: list[dict]) -> list[HeadRow]:
    """One :class:`HeadRow` per head of the runs (runs without ``eval_sample`` are skipped)."""
    by_head: dict[str, list[dict]] = {}
    for res in results:
        if "eval_sample" in res and res["eval"].get("outcomes"):
            by_head.setdefault(res["policy"], []).append(res)
    rows = []
    for policy in sorted(by_head, key=_order):
        runs = sorted(by_head[policy], key=lambda r: r["seed"])
        success, sides, per_seed = {}, {}, {}
        for rule, key in _RULES.items():
            success[rule] = confidence_interval([r[key]["success_rate"] for r in runs])
            per_seed[rule] = [side_split([r[key]["outcomes"]]) for r in runs]
            sides[rule] = side_split([r[key]["outcomes"] for r in runs])
        rows.append(HeadRow(policy, len(runs), success, sides, per_seed))
    return rows


def unimodal_rows(results: list[dict]) -> list[dict]:
    """Per task, algorithm and head: final normalized return (mean, CI), seeds, and the
    ratio to the Gaussian head's on the same task and algorithm."""
    groups: dict[tuple[str, str, str], list[float]] = {}
    for res in results:
        groups.setdefault((res["task"], res["algo"], res["policy"]), []).append(res["eval"]["normalized_return"])
    rows = []
    for task, algo in sorted({(t, a) for t, a, _ in groups}):
        base = groups.get((task, algo, "gaussian"))
        base_mean = confidence_interval(base)[0] if base else None
        for policy in sorted((p for t, a, p in groups if (t, a) == (task, algo)), key=_order):
            values = groups[(task, algo, policy)]
            mean, half = confidence_interval(values)
            rows.append({"task": task, "algo": algo, "policy": policy, "mean": mean, "half_width": half,
                         "seeds": len(values), "ratio": mean / base_mean if base_mean else None})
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
    path = run_dir / "checkpoint.pt"
    state = load_torch_file(path, what="checkpoint")
    if not isinstance(state, dict) or "policy" not in state:
        raise CheckpointError(f"checkpoint {path} has no 'policy' entry: it is not a BC checkpoint")
    env = make_env(cfg.env.name)
    policy = policy_from_config(cfg, env.observation_spec[keys.OBSERVATION], env.action_spec)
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
