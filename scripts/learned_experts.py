"""The shipped learned experts: their training budget, returns and training curves.

``python scripts/learned_experts.py --doc docs/learned_experts.md --png docs/learned_experts.png``

Reads each shipped expert's metadata (``torchrl_il/experts/weights/<task>.json``) and its
committed training log (``docs/training_logs/<task>/training_log.json``), re-evaluates the
shipped weights on task seeds 0-9 as the registry loads them, and writes a table and a
figure of the evaluation return against agent steps during training.
"""

import argparse
import json
import os
from pathlib import Path

from torchrl_il import keys
from torchrl_il.envs import make_env
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import make_expert
from torchrl_il.experts.learned import learned_expert_path, shipped_experts
from torchrl_il.io import write_doc_section

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "docs" / "training_logs"
THRESHOLDS = {"cheetah_run": 550, "walker_walk": 850}
# SAC at 1M steps and TD-MPC2's final returns, for reference.
REFERENCE = {"cheetah_run": (730, 896), "walker_walk": (957, 981)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--doc", type=Path, default=None)
    parser.add_argument("--png", type=Path, default=None)
    args = parser.parse_args()
    rows = [
        "| task | action repeat | agent steps | control steps | SAC updates | training time | selected at step | "
        f"return, {args.episodes} episodes (seeds 0-{args.episodes - 1}) | min | threshold | SAC 1M / TD-MPC2 | file |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    curves = {}
    for task in shipped_experts():
        path = learned_expert_path(task)
        expert = make_expert(task, "learned", action_spec=make_env(task).action_spec, action_key=keys.ACTION)
        meta, training = expert.metadata, expert.metadata["training"]
        result = evaluate(expert, task, episodes=args.episodes, seed=0)
        sac, tdmpc2 = REFERENCE.get(task, ("-", "-"))
        rows.append(
            f"| {task} | {meta['action_repeat']} | {training['steps']:,} | {training['control_steps']:,} | "
            f"{training['updates']:,} | {training['train_s'] / 60:.0f} min, {training['threads']} thread | "
            f"{training['selected_step']:,} | {result.return_mean:.1f} ± {result.return_std:.1f} | "
            f"{min(result.returns):.1f} | {THRESHOLDS.get(task, '-')} | {sac} / {tdmpc2} | "
            f"{path.stat().st_size / 1024:.0f} KiB |"
        )
        log_file = LOGS / task / "training_log.json"
        if log_file.exists():
            curves[task] = json.loads(log_file.read_text())["history"]
    table = "\n".join(rows) + "\n"
    print(table, end="")
    body = (
        "## Shipped experts\n\nProduced by:\n\n```bash\n"
        "OMP_NUM_THREADS=1 python scripts/train_expert.py env=cheetah_run sac.total_steps=220000 "
        "hydra.run.dir=outputs/experts/cheetah_run_s0\n"
        "OMP_NUM_THREADS=1 python scripts/train_expert.py env=walker_walk sac.total_steps=100000 "
        "hydra.run.dir=outputs/experts/walker_walk_s0\n"
        "python scripts/learned_experts.py --doc docs/learned_experts.md --png docs/learned_experts.png\n```\n\n"
        "The two trainings ran side by side, one CPU thread each, on the 2-core machine, with other jobs beside them for part of the time, so the times are upper bounds (the walker's "
        "budget is smaller: it was past 950 on its evaluation seeds by 90k steps). Agent steps are "
        "summed over the 4 collection environments; each is `action repeat` control steps of the task. "
        "`training time` is the wall time of collection and updates (evaluations and checkpoints "
        "excluded). The exported actor is the one of the best evaluation during training (5 episodes on "
        "seeds 1000-1004, away from the seeds of this table). The returns here are re-measured from the "
        "shipped files. Training logs: `docs/training_logs/<task>/`.\n\n" + table
    )
    if curves:
        body += "\n![Evaluation return during SAC training](learned_experts.png)\n"
    if args.doc is not None:
        write_doc_section(args.doc, "learned-experts", body)
    if args.png is not None and curves:
        os.environ.setdefault("MPLBACKEND", "Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 3.8))
        for task, history in curves.items():
            line, = ax.plot([h["step"] for h in history], [h["return_mean"] for h in history], label=task)
            if task in THRESHOLDS:
                ax.axhline(THRESHOLDS[task], color=line.get_color(), linestyle=":", linewidth=1)
        ax.set_xlabel("agent steps")
        ax.set_ylabel("evaluation return (5 episodes)")
        ax.set_title("SAC experts: evaluation return during training (dotted: thresholds)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.png, dpi=120)


if __name__ == "__main__":
    main()
