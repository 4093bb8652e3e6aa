"""Looking up a task's expert by kind."""

from __future__ import annotations

from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.envs.registry import get_task
from torchrl_il.experts.base import Expert, ScriptedExpert

__all__ = ["EXPERT_KINDS", "make_expert"]

EXPERT_KINDS = ("scripted",)


def make_expert(
    task: str,
    kind: str = "scripted",
    *,
    action_spec: TensorSpec,
    action_key: str = keys.EXPERT_ACTION,
) -> Expert:
    """Builds the expert of a registered task.

    Args:
        task: a registered task name.
        kind: which expert; ``"scripted"`` (a hand-designed controller) for now.
        action_spec: the task's action spec (``env.action_spec``).
        action_key: where the expert writes; ``"action"`` makes it the acting policy.

    Returns:
        An :class:`~torchrl_il.experts.Expert`.
    """
    if kind not in EXPERT_KINDS:
        raise ValueError(f"unknown expert kind {kind!r}; valid kinds: {', '.join(EXPERT_KINDS)}")
    spec = get_task(task)
    return ScriptedExpert(spec.expert(), action_spec, action_key=action_key)
