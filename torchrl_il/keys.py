"""The shared vocabulary of TensorDict entries.

Every module of the library reads and writes these names; none spells the
strings itself, so renaming an entry is a one-line change here.
"""

OBSERVATION = "observation"
ACTION = "action"
EXPERT_ACTION = "expert_action"
LEARNER_ACTION = "learner_action"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
IS_INIT = "is_init"
STEP_COUNT = "step_count"
EPISODE_REWARD = "episode_reward"
EPISODE = "episode"
NEXT = "next"
LOC = "loc"
SCALE = "scale"
SAMPLE_LOG_PROB = "sample_log_prob"

__all__ = [
    "OBSERVATION",
    "ACTION",
    "EXPERT_ACTION",
    "LEARNER_ACTION",
    "REWARD",
    "DONE",
    "TERMINATED",
    "TRUNCATED",
    "IS_INIT",
    "STEP_COUNT",
    "EPISODE_REWARD",
    "EPISODE",
    "NEXT",
    "LOC",
    "SCALE",
    "SAMPLE_LOG_PROB",
]
