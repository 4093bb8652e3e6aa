"""Scripted expert for ``point_mass_cue``: remember the cue, then drive to its goal."""

from __future__ import annotations

import torch
from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.envs.point_mass_cue import CUE, GOAL_DISTANCE, POSITION, VELOCITY
from torchrl_il.experts.base import Expert

__all__ = ["PointMassCueExpert"]


class PointMassCueExpert(Expert):
    """Remembers the goal the cue shows and drives to it with a PD law.

    The memory is the expert's state ``("expert_state", "goal")``, the goal's unit
    direction (``(0, 0)`` = no cue seen yet): wherever the observation's cue is
    non-zero the memory becomes the cue, elsewhere it keeps its value. The state is
    cleared where ``"is_init"`` is set, so each episode of each environment starts
    with no goal and reads its own cue at its first step.

    The action is ``kp * (GOAL_DISTANCE * goal - position) - kd * velocity``, clipped
    to ``[-1, 1]``, and zero while no goal is remembered. During the cue the task
    ignores the action (its actuators are off); from the release on the law drives
    the mass straight to the goal. The gains keep it smooth and inside the bounds:
    the largest command, at the release, is ``kp * GOAL_DISTANCE`` (0.7 by default),
    and with the task's damping the closed loop is slightly overdamped, so the mass
    settles in the goal without overshooting it.

    Args:
        action_spec: the task's action spec.

    Keyword Args:
        seed: unused (the expert draws nothing); accepted as for every task's expert.
        kp: proportional gain on the position error.
        kd: derivative gain on the velocity.
        observation_key: the entry read.
        action_key: the entry written; ``"action"`` to act.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> env = make_env("point_mass_cue", num_envs=4)
        >>> expert = make_expert("point_mass_cue", action_spec=env.action_spec)
        >>> env = env.append_transform(expert.make_primer())
        >>> td = expert(env.reset())
        >>> td["next", "expert_state", "goal"][:, 0].abs().tolist()
        [1.0, 1.0, 1.0, 1.0]
    """

    state_shapes = {"goal": ((2,), torch.float32)}

    def __init__(
        self,
        action_spec: TensorSpec,
        *,
        seed: int = 0,
        kp: float = 3.5,
        kd: float = 0.5,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.EXPERT_ACTION,
    ) -> None:
        if kp <= 0 or kd < 0:
            raise ValueError(f"kp must be positive and kd non-negative, got kp={kp}, kd={kd}")
        super().__init__(action_spec, observation_key=observation_key, action_key=action_key)
        self.seed = seed
        self.kp = kp
        self.kd = kd

    def remember(self, observation: torch.Tensor, held: torch.Tensor) -> torch.Tensor:
        """The goal in memory after this observation, ``[..., 2]``: the cue where it is shown."""
        cue = observation[..., CUE]
        shown = (cue != 0).any(-1, keepdim=True)
        return torch.where(shown, cue, held.to(cue.dtype))

    def act(self, observation, state):
        observation = observation.to(torch.float32)
        goal = self.remember(observation, state["goal"])
        position = observation[..., POSITION]
        velocity = observation[..., VELOCITY]
        action = self.kp * (GOAL_DISTANCE * goal - position) - self.kd * velocity
        known = (goal != 0).any(-1, keepdim=True)
        action = torch.where(known, action.clamp(-1.0, 1.0), torch.zeros_like(action))
        return action, {"goal": goal.to(torch.float32)}
