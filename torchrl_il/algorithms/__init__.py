"""Algorithms: each a Hydra ``algo`` choice that turns expert access into a policy."""

from torchrl_il.algorithms.bc import BCTrainer
from torchrl_il.algorithms.behavioral_cloning import get_demonstrations, run_bc
from torchrl_il.algorithms.context import RunContext

#: name -> ``algorithm(ctx) -> outcome`` (``eval``, ``data``, timings, ``step``).
ALGORITHMS = {"bc": run_bc}

__all__ = ["ALGORITHMS", "BCTrainer", "RunContext", "get_demonstrations", "run_bc"]
