"""The cue task's classifier check: the goal is read off the cue, and not after it."""

import pytest

from torchrl_il.analysis.memory import post_cue_goal_accuracy


@pytest.mark.parametrize("actions", ["random", "zero"])
def test_goal_is_not_predictable_after_the_cue(actions):
    accuracy = post_cue_goal_accuracy(400, seed=0, actions=actions)
    assert accuracy["cue"] >= 0.95
    for name in ("release", "post_cue"):
        assert 0.4 <= accuracy[name] <= 0.6, accuracy
        # No better than always guessing the goal most frequent in training.
        assert accuracy[name] <= accuracy["chance"] + 1e-6, accuracy


def test_classifier_check_refuses_bad_arguments():
    with pytest.raises(ValueError, match="actions must be 'random' or 'zero', got 'expert'"):
        post_cue_goal_accuracy(actions="expert")
    with pytest.raises(ValueError, match="post_steps must be in"):
        post_cue_goal_accuracy(post_steps=0)
