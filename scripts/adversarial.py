"""BC, DAgger and GAIL from 10 demonstrations: ``python scripts/adversarial.py MULTIRUN_DIR ...``.

Reads the ``results.json`` of the runs below the given directories (the sweeps of
``+experiment=adversarial``, ``adversarial_bc``, ``adversarial_dagger``, ``adversarial_bcinit``), prints the table of final
normalized return with the expert labels and environment steps each algorithm used,
and draws normalized return against environment steps: GAIL's evaluations along its
run, DAgger's rounds at their label counts, BC at its demonstrations.
With ``--doc`` it writes its section of the results page, with ``--png`` the figure.
"""

import argparse
import os
import sys
from pathlib import Path

from torchrl_il.analysis.adversarial import comparison_rows, comparison_table, dagger_curve, gail_curve
from torchrl_il.io import write_doc_section
from torchrl_il.sweeps import read_sweep

COMMANDS = """OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial
OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial_bc
OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial_dagger
OMP_NUM_THREADS=1 python scripts/train.py -m +experiment=adversarial_bcinit
python scripts/adversarial.py multirun/adversarial multirun/adversarial_bc multirun/adversarial_dagger multirun/adversarial_bcinit --doc docs/results.md --png docs/adversarial.png"""


def _verdicts(rows: list[dict]) -> list[str]:
    by = {(r["task"], r["algo"]): r for r in rows}
    lines = []
    for task in sorted({r["task"] for r in rows}):
        bc = by.get((task, "bc"))
        for label, name in (("gail", "GAIL"), ("gail+bc", "GAIL with BC pre-training")):
            gail = by.get((task, label))
            if bc is None or gail is None:
                continue
            verdict = "beats" if gail["mean"] > bc["mean"] else "does not beat"
            overlap = abs(gail["mean"] - bc["mean"]) <= (gail["half_width"] + bc["half_width"])
            lines.append(
                f"- {task}: {name} ({gail['mean']:.3f}) {verdict} BC ({bc['mean']:.3f}) in the mean over seeds, "
                f"from the same {bc['expert_labels']:,.0f} demonstration labels, with "
                f"{gail['env_steps'] - gail['expert_labels']:,.0f} environment steps of its own"
                + ("; the two 95% intervals overlap" if overlap else "; the two 95% intervals are apart")
                + ("; every seed of it is above every seed of BC." if min(gail["per_seed"]) > max(bc["per_seed"])
                   else ".")
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path)
    parser.add_argument("--doc", type=Path, default=None)
    parser.add_argument("--png", type=Path, default=None)
    args = parser.parse_args()
    try:
        contents = [read_sweep(d, require=False) for d in args.dirs]
        results = [r for c in contents for r in c.results]
        if not results:
            raise FileNotFoundError(f"no results.json below {', '.join(map(str, args.dirs))}: no run there completed")
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    for c in contents:
        if c.missing:
            print(c.missing_line(), file=sys.stderr)
    rows = comparison_rows(results)
    table = comparison_table(rows)
    verdicts = _verdicts(rows)
    print(table + "\n".join(verdicts))
    tasks = sorted({r["task"] for r in rows})
    if args.png is not None:
        os.environ.setdefault("MPLBACKEND", "Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 3.8), squeeze=False)
        for ax, task in zip(axes[0], tasks):
            for name, curve, style, color in (("GAIL", gail_curve(results, task), "-", "C0"),
                                              ("GAIL, BC pre-trained", gail_curve(results, task, "gail+bc"), "-.", "C1"),
                                              ("DAgger", dagger_curve(results, task), "--", "C2")):
                if curve:
                    xs, ms, hs = zip(*curve)
                    ax.plot(xs, ms, style, color=color, marker="o", markersize=3, label=name)
                    ax.fill_between(xs, [m - h for m, h in zip(ms, hs)], [m + h for m, h in zip(ms, hs)],
                                    color=color, alpha=0.2)
            bc = next((r for r in rows if r["task"] == task and r["algo"] == "bc"), None)
            if bc is not None:
                ax.errorbar([bc["env_steps"]], [bc["mean"]], yerr=[[0 if bc["half_width"] != bc["half_width"] else bc["half_width"]]],
                            fmt="s", color="black", capsize=3, label="BC (10 demonstrations)")
            ax.set_xscale("log")
            ax.set_xlabel("environment steps (demonstrations included)")
            ax.set_ylabel("normalized return")
            ax.set_title(task)
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.png, dpi=120)
    if args.doc is not None:
        n = len(results)
        body = (
            "## Adversarial imitation (GAIL with a SAC learner) against BC and DAgger\n\nProduced by:\n\n```bash\n"
            f"{COMMANDS}\n```\n\n{n} runs. Each cell is the final normalized return, mean ± the half-width of the "
            "95% Student-t confidence interval over seeds. Environment steps count every step taken in the task "
            "to produce a run's data: BC's are its demonstrations (each one expert label), DAgger's its "
            "demonstrations and labelled rollouts (every visited state is one label), GAIL's the demonstrations "
            "plus its own unlabelled steps. `minutes per run` is the wall time of one run on one CPU thread, with "
            "two to four jobs sharing the 2 cores, so it is an upper bound.\n\n" + table + "\n" + "\n".join(verdicts) + "\n"
        )
        if args.png is not None:
            body += f"\n![Normalized return against environment steps]({args.png.name})\n"
        write_doc_section(args.doc, "adversarial", body)


if __name__ == "__main__":
    main()
