"""Collection from environments: expert demonstrations, corrective labels, the expert/learner
mixture and its gates, beta schedules, chunk labels from the expert's own rollouts, and the
labelling strategies of interactive imitation."""

from torchrl_il.collectors.chunk_labels import ChunkLabeller, chunk_length
from torchrl_il.collectors.corrective import collect_corrective
from torchrl_il.collectors.demonstrations import collect_demonstrations, collect_episodes, episodes_from_batch
from torchrl_il.collectors.gates import (
    ACTION_SPREAD,
    ENSEMBLE_GATES,
    GATES,
    EnsembleDAggerGate,
    EnsembleGate,
    ExpertGate,
    Gate,
)
from torchrl_il.collectors.mixture import MIXTURE_STATE, MixturePolicy, add_primers, environment_generators
from torchrl_il.collectors.rollouts import (
    COLLECTORS,
    TRANSITION_KEYS,
    collect_rollouts,
    environment_layout,
    make_multiprocess_collector,
)
from torchrl_il.collectors.rounds import LabellingStrategy, RoundContext, RoundData
from torchrl_il.collectors.schedules import (
    BETA_SCHEDULES,
    BetaSchedule,
    ConstantBeta,
    ExponentialBeta,
    FirstRoundBeta,
    LinearBeta,
    make_beta_schedule,
)
from torchrl_il.collectors.strategies import (
    BetaMixtureRollouts,
    CorrectiveLabels,
    ExpertDemonstrations,
    GatedRollouts,
    GatedTakeovers,
    NoisyExpertRollouts,
)

__all__ = [
    "ACTION_SPREAD",
    "BETA_SCHEDULES",
    "BetaMixtureRollouts",
    "BetaSchedule",
    "COLLECTORS",
    "ChunkLabeller",
    "ConstantBeta",
    "CorrectiveLabels",
    "ENSEMBLE_GATES",
    "EnsembleDAggerGate",
    "EnsembleGate",
    "ExpertDemonstrations",
    "ExpertGate",
    "ExponentialBeta",
    "FirstRoundBeta",
    "GATES",
    "Gate",
    "GatedRollouts",
    "GatedTakeovers",
    "LabellingStrategy",
    "LinearBeta",
    "MIXTURE_STATE",
    "MixturePolicy",
    "NoisyExpertRollouts",
    "RoundContext",
    "RoundData",
    "TRANSITION_KEYS",
    "add_primers",
    "chunk_length",
    "collect_corrective",
    "collect_demonstrations",
    "collect_episodes",
    "collect_rollouts",
    "environment_generators",
    "environment_layout",
    "episodes_from_batch",
    "make_beta_schedule",
    "make_multiprocess_collector",
]
