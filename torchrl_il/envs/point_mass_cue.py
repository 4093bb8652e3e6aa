"""``point_mass_cue``: a point mass that must remember which of two goals it was shown.

The arena is the dm-control ``point_mass`` square (two actuated slide joints, action
in ``[-1, 1]^2``, twice the suite's gear) with two identical targets at
``(+-GOAL_DISTANCE, 0)``. Every episode starts with the mass at rest exactly at the
origin; the task draws one of the two goals, with equal probability, from its random
state. The goal is shown by the cue entry of the observation (``"visible_cue"``) for
the first ``CUE_STEPS`` observations only (the one after the reset included), and the
cue is exactly zero afterwards. While it is shown, the task gates the actuators off (the
control is zero whatever the action), so the mass stays exactly at the origin with
zero velocity: at the first observation after the cue, the *release*, the physical
state is the same for both goals, and nothing but a memory of the cue tells them
apart. A policy of the current observation alone can only guess (half of the
episodes); a policy with memory can succeed in all of them.

Contacts are disabled, as in the suite's point mass, and the two targets look the
same, so the scene does not show the goal either. Episodes have a fixed length
(``EPISODE_STEPS``) and never terminate early.
"""

from __future__ import annotations

import collections
import math

import numpy as np
import torch
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import rewards

from torchrl_il.envs.point_mass_arena import arena_mjcf, build_arena_environment
from torchrl_il.envs.registry import seeds_task_only

__all__ = [
    "CONTROL_TIMESTEP",
    "CUE",
    "CUE_STEPS",
    "EPISODE_STEPS",
    "GOAL_DISTANCE",
    "GOAL_RADIUS",
    "MASS_RADIUS",
    "POSITION",
    "SUCCESS_LEVEL",
    "SUCCESS_WINDOW",
    "VELOCITY",
    "PointMassCue",
    "build_point_mass_cue",
    "cue_outcome",
    "cue_success",
]

#: The goals sit at ``(+-GOAL_DISTANCE, 0)``; ``GOAL_RADIUS`` is the radius of each
#: target, within which the mass's centre is in it (m).
GOAL_DISTANCE = 0.2
GOAL_RADIUS = 0.03
#: The radius of the point mass (m).
MASS_RADIUS = 0.01
#: How many observations show the cue, the one after the reset included; the
#: actuators are off for as many steps.
CUE_STEPS = 10
#: Steps of ``CONTROL_TIMESTEP`` seconds per episode (4 s).
CONTROL_TIMESTEP = 0.02
EPISODE_STEPS = 200
#: Success: the mean reward of the last ``SUCCESS_WINDOW`` steps of the episode is
#: at least ``SUCCESS_LEVEL`` (``settled_in_target`` of the suite's reaching tasks,
#: over a window that fits the shorter episode).
SUCCESS_WINDOW = 50
SUCCESS_LEVEL = 0.8

#: Columns of the flat observation: the entries in dm-control order, which is also
#: the sorted order, so both environment paths of :func:`~torchrl_il.envs.make_env`
#: agree (the single-environment path concatenates the entries sorted by name; hence
#: the cue's name, which sorts after ``"velocity"``).
POSITION = slice(0, 2)
VELOCITY = slice(2, 4)
CUE = slice(4, 6)

#: Actuator gear: twice the suite point mass's, as in ``point_mass_obstacle``.
GEAR = 0.2

_OBS_DIM = 6
_GOALS = np.array([[GOAL_DISTANCE, 0.0], [-GOAL_DISTANCE, 0.0]])

_MODEL = arena_mjcf(
    "point mass cue",
    f"""\
    <geom name="goal_pos" type="sphere" pos="{GOAL_DISTANCE} 0 .01" size="{GOAL_RADIUS}"
          material="target"/>
    <geom name="goal_neg" type="sphere" pos="{-GOAL_DISTANCE} 0 .01" size="{GOAL_RADIUS}"
          material="target"/>
""",
    gear=GEAR,
    mass_radius=MASS_RADIUS,
    timestep=CONTROL_TIMESTEP,
)


def _elapsed_steps(physics: mujoco.Physics) -> int:
    # One physics step per control step, and the reset sets the time to zero.
    return int(round(physics.data.time / CONTROL_TIMESTEP))


class PointMassCue(base.Task):
    """Reach the goal that the cue showed at the start, after the cue is gone.

    Observations (flattened by the library to one float32 ``"observation"`` of 6
    columns, in this order): ``"position"`` ``(x, y)`` of the mass, ``"velocity"``
    ``(vx, vy)``, and the cue ``"visible_cue"``, the goal's unit direction ``(+-1, 0)``
    for the first ``CUE_STEPS`` observations of the episode and ``(0, 0)`` after them.

    For the first ``CUE_STEPS`` steps the control is zero whatever the action, so the
    mass is at rest at the origin until the cue is gone.

    The reward is ``rewards.tolerance`` of the distance to the episode's goal (1
    within ``GOAL_RADIUS``, a Gaussian tail of the same width outside, as in the
    suite's point mass); at the other target it is 0.

    Args:
        random: the task's random state or its integer seed, as for suite tasks.
    """

    def __init__(self, random=None) -> None:
        super().__init__(random=random)
        self.goal = _GOALS[0].copy()

    def initialize_episode(self, physics: mujoco.Physics) -> None:
        """Places the mass at rest at the origin and draws the goal."""
        physics.named.data.qpos[:] = 0.0
        physics.named.data.qvel[:] = 0.0
        # A fair coin: the goal at +x under 0.5.
        self.goal = _GOALS[0 if self.random.uniform() < 0.5 else 1].copy()
        super().initialize_episode(physics)

    def before_step(self, action, physics: mujoco.Physics) -> None:
        """Sets the control to ``action``, or to zero while the cue is shown."""
        if _elapsed_steps(physics) < CUE_STEPS:
            action = np.zeros(physics.model.nu)
        super().before_step(action, physics)

    def get_observation(self, physics: mujoco.Physics) -> collections.OrderedDict:
        """Position, velocity, and the cue (zero after the first ``CUE_STEPS`` observations)."""
        obs = collections.OrderedDict()
        obs["position"] = physics.position().copy()
        obs["velocity"] = physics.velocity().copy()
        shown = _elapsed_steps(physics) < CUE_STEPS
        obs["visible_cue"] = self.goal / GOAL_DISTANCE if shown else np.zeros(2)
        return obs

    def get_reward(self, physics: mujoco.Physics) -> float:
        """Closeness to the episode's goal."""
        x, y = physics.position()
        return float(
            rewards.tolerance(
                math.hypot(self.goal[0] - x, self.goal[1] - y),
                bounds=(0.0, GOAL_RADIUS),
                margin=GOAL_RADIUS,
            )
        )


@seeds_task_only
def build_point_mass_cue(seed: int | None = None) -> control.Environment:
    """Builds the ``point_mass_cue`` dm-control environment.

    Args:
        seed: the task seed (its goals); ``None`` for a random one.

    Returns:
        A ``control.Environment`` with episodes of ``EPISODE_STEPS`` steps.

    Example:
        >>> env = build_point_mass_cue(0)
        >>> list(env.reset().observation)
        ['position', 'velocity', 'visible_cue']
    """
    return build_arena_environment(_MODEL, PointMassCue(random=seed), episode_steps=EPISODE_STEPS,
                                   control_timestep=CONTROL_TIMESTEP)


def cue_success(rewards: torch.Tensor) -> torch.Tensor:
    """``True`` where an episode ends settled in its goal.

    The mean reward of the episode's last ``SUCCESS_WINDOW`` steps is at least
    ``SUCCESS_LEVEL``. Episodes have a fixed length, so the episode is the first
    ``EPISODE_STEPS`` rewards of each row: rows of a longer rollout (zero after the
    episode's end) are judged on the episode alone.

    Args:
        rewards: ``[..., T]`` per-step rewards from each episode's first step.

    Returns:
        A ``[...]`` bool tensor.
    """
    return rewards[..., :EPISODE_STEPS][..., -SUCCESS_WINDOW:].mean(-1) >= SUCCESS_LEVEL


def cue_outcome(observations: torch.Tensor) -> dict[str, torch.Tensor]:
    """How episodes of ``point_mass_cue`` went, from their observations.

    Args:
        observations: ``[..., T, 6]`` flat observations after each step of each
            episode (its last one repeated after its end).

    Returns:
        A dict of ``[...]`` int64 tensors:

        * ``"side"``: the target the mass is in at the last step, ``+1`` for the one
          at ``+x``, ``-1`` for the one at ``-x``, ``0`` for neither.
        * ``"cued"``: the goal the cue showed, ``+1`` / ``-1``, the sign of its ``x``
          at the first step; ``0`` if the cue is zero there.

    Raises:
        ValueError: the observations are not ``[..., T, 6]``.

    Example:
        >>> import torch
        >>> obs = torch.zeros(30, 6)
        >>> obs[:, 0] = torch.linspace(0.0, -0.2, 30)
        >>> obs[:5, 4] = -1.0
        >>> {name: int(value) for name, value in cue_outcome(obs).items()}
        {'side': -1, 'cued': -1}
    """
    if observations.ndim < 2 or observations.shape[-1] != _OBS_DIM:
        raise ValueError(
            f"observations must be [..., T, {_OBS_DIM}], got shape {tuple(observations.shape)}"
        )
    final = observations[..., -1, POSITION].to(torch.float64)
    goals = final.new_tensor(_GOALS)
    inside = torch.linalg.vector_norm(final.unsqueeze(-2) - goals, dim=-1) <= GOAL_RADIUS
    side = inside[..., 0].to(torch.int64) - inside[..., 1].to(torch.int64)
    cued = torch.sign(observations[..., 0, CUE][..., 0]).to(torch.int64)
    return {"side": side, "cued": cued}
