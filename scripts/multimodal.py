"""The multimodal study: ``python scripts/multimodal.py obstacle|unimodal|settings MULTIRUN_DIR``.

``obstacle MULTIRUN_DIR`` (runs of ``+experiment=multimodal``): success by number of
demonstrations, policy head and acting rule on ``point_mass_obstacle``, the side of the
obstacle the successful episodes took, the study's claims on each block of five seeds,
and (with ``--png``) figures of the trained heads of one seed.
``unimodal MULTIRUN_DIR`` (runs of ``+experiment=multimodal_unimodal``): each head's
final normalized return beside the Gaussian head's, per task
(:mod:`torchrl_il.analysis.multimodal`). ``settings DIR``: one folder below ``DIR`` per
setting of a head, each a sweep of ``+experiment=multimodal``; their obstacle figures side by
side (how a head's defaults are chosen, in docs/defaults.md). With ``--doc`` each writes its
section of the page.
"""

import argparse
import os
import sys
from pathlib import Path

import torch

from torchrl_il.analysis.multimodal import obstacle_section, read_results, settings_section, unimodal_section
from torchrl_il.cli import fail
from torchrl_il.io import write_doc_section
from torchrl_il.run_dir import NoRunsSelectedError


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=("obstacle", "unimodal", "settings"))
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--doc", type=Path, default=None, help="write this study's section of a results page")
    parser.add_argument("--png", type=Path, default=None, help="obstacle: where the figure goes")
    parser.add_argument("--figure-seed", type=int, default=0, help="obstacle: the run seed drawn in the figure")
    parser.add_argument("--figure-demos", type=int, default=None,
                        help="obstacle: the demonstrations of the runs drawn in the figure (default: the most)")
    parser.add_argument("--figure-episodes", type=int, default=20)
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--episodes", type=int, default=0,
                        help="unimodal: evaluate each run's final policy again on this many episodes")
    parser.add_argument("--jobs", type=int, default=1, help="unimodal: runs evaluated at a time (processes)")
    parser.add_argument("--section", default=None,
                        help="the page's section to write (default: multimodal-<study>), "
                             "for a table beside the one already there")
    args = parser.parse_args(argv)
    if not args.multirun_dir.is_dir():
        print(f"error: {args.multirun_dir} is not a directory", file=sys.stderr)
        return 2
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    try:
        if args.study == "settings":
            folders = sorted(p for p in args.multirun_dir.iterdir() if p.is_dir())
            if not folders:
                fail(f"{args.multirun_dir} holds no sweep folders (one per setting)")
            body = settings_section({p.name: read_results(p) for p in folders}, doc=args.doc,
                                    root=args.multirun_dir, section=args.section)
            print(body)
            if args.doc:
                write_doc_section(args.doc, args.section or "multimodal-settings", body)
            return 0
        sweep = read_results(args.multirun_dir)
        if sweep.missing:
            print(sweep.missing_line(), file=sys.stderr)
        if args.study == "obstacle":
            body = obstacle_section(sweep, doc=args.doc, png=args.png, figure_seed=args.figure_seed,
                                    figure_demos=args.figure_demos,
                                    figure_episodes=args.figure_episodes, samples=args.samples,
                                    section=args.section)
        else:
            body = unimodal_section(sweep, doc=args.doc, episodes=args.episodes, jobs=args.jobs,
                                    section=args.section)
    except NoRunsSelectedError as err:
        raise SystemExit(f"error: {err}") from None
    except (ValueError, FileNotFoundError) as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        fail(str(err))
    print(body)
    if args.doc:
        write_doc_section(args.doc, args.section or f"multimodal-{args.study}", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
