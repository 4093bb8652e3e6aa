"""Algorithms: each a Hydra ``algo`` choice that turns expert access into a policy."""

from torchrl_il.algorithms.airl import run_airl
from torchrl_il.algorithms.behavioral_cloning import get_demonstrations, run_bc
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.corrective import run_bc_corrective
from torchrl_il.algorithms.dagger import run_dagger
from torchrl_il.algorithms.dart import run_dart
from torchrl_il.algorithms.ensemble_dagger import run_ensemble_dagger
from torchrl_il.algorithms.gail import run_gail
from torchrl_il.algorithms.hg_dagger import run_hg_dagger
from torchrl_il.algorithms.interactive import InteractiveRun, run_interactive
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.algorithms.sqil import run_sqil

#: name -> ``algorithm(ctx) -> AlgorithmResult``.
ALGORITHMS = {
    "airl": run_airl,
    "bc": run_bc,
    "bc_corrective": run_bc_corrective,
    "dagger": run_dagger,
    "dart": run_dart,
    "ensemble_dagger": run_ensemble_dagger,
    "gail": run_gail,
    "hg_dagger": run_hg_dagger,
    "hg_dagger_ensemble": run_hg_dagger,
    "sqil": run_sqil,
}

__all__ = [
    "ALGORITHMS",
    "AlgorithmResult",
    "InteractiveRun",
    "RunContext",
    "get_demonstrations",
    "run_airl",
    "run_bc",
    "run_bc_corrective",
    "run_dagger",
    "run_dart",
    "run_ensemble_dagger",
    "run_gail",
    "run_hg_dagger",
    "run_interactive",
    "run_sqil",
]
