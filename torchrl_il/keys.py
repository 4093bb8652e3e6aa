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
# Interactive collection: who acted, where a transition came from, in which round.
EXPERT_ACTED = "expert_acted"
SOURCE = "source"
ROUND = "round"
# An ensemble policy's spread: the largest std of its members' actions over the range.
ACTION_SPREAD = "action_spread"
# Causal confusion: the action executed at the previous step, a nuisance the learner may see.
PREV_ACTION = "prev_action"
# Action chunks: the k actions a chunked head predicts, the k labels it is trained on,
# and where those labels run past the end of their episode.
ACTION_CHUNK = "action_chunk"
EXPERT_ACTION_CHUNK = "expert_action_chunk"
CHUNK_IS_PAD = "chunk_is_pad"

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
    "EXPERT_ACTED",
    "SOURCE",
    "ROUND",
    "ACTION_SPREAD",
    "PREV_ACTION",
    "ACTION_CHUNK",
    "EXPERT_ACTION_CHUNK",
    "CHUNK_IS_PAD",
]
