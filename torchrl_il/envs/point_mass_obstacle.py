"""``point_mass_obstacle``: a point mass that must go round an obstacle, left or right.

The arena is the dm-control ``point_mass`` square (two actuated slide joints, action
in ``[-1, 1]^2``, twice the suite's gear) with a round obstacle in the middle. The
mass starts at rest just in front of the obstacle on the axis of symmetry ``y = 0``,
the goal sits at the ``+x`` end on the same axis, and there is room to pass the
obstacle on either side. Going round on the
left (``y > 0``) and on the right (``y < 0``) are equally good, so an expert that
picks a side by a coin is bimodal at the start, and the average of its two actions,
straight ahead, runs into the obstacle.

Contacts are disabled, as in the suite's point mass: the mass passes through the
obstacle, and *touching* is a distance test, the centre of the mass within
``OBSTACLE_RADIUS + MASS_RADIUS`` of the obstacle's centre. Episodes have a fixed
length (``EPISODE_STEPS``) and never terminate early.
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
    "EPISODE_STEPS",
    "GOAL",
    "GOAL_RADIUS",
    "MASS_RADIUS",
    "OBSTACLE",
    "OBSTACLE_RADIUS",
    "POSITION",
    "TO_GOAL",
    "VELOCITY",
    "PointMassObstacle",
    "build_point_mass_obstacle",
    "obstacle_outcome",
    "obstacle_success",
]

#: The obstacle's centre and radius (m).
OBSTACLE = (0.0, 0.0)
OBSTACLE_RADIUS = 0.07
#: The radius of the point mass (m).
MASS_RADIUS = 0.01
#: The goal's centre, and how close to it the mass's centre must come to reach it (m).
GOAL = (0.22, 0.0)
GOAL_RADIUS = 0.03
#: Start: ``x`` uniform in ``START_X +- START_X_SPREAD``, ``y`` uniform in
#: ``+- START_Y_SPREAD``, at rest.
START_X = -0.125
START_X_SPREAD = 0.005
START_Y_SPREAD = 0.002
#: Steps of ``CONTROL_TIMESTEP`` seconds per episode (5 s).
CONTROL_TIMESTEP = 0.02
EPISODE_STEPS = 250

#: Columns of the flat observation: the entries in dm-control order (also the sorted
#: order, so both environment paths of :func:`~torchrl_il.envs.make_env` agree).
POSITION = slice(0, 2)
TO_GOAL = slice(2, 4)
VELOCITY = slice(4, 6)

#: Actuator gear: twice the suite point mass's, so that the expert steers with half the
#: action range (see :class:`~torchrl_il.experts.scripted.PointMassObstacleExpert`).
GEAR = 0.2

_TOUCH_DISTANCE = OBSTACLE_RADIUS + MASS_RADIUS
# Reward shaping: 0.1 of the goal reward at 0.2 m from the goal's edge.
_REWARD_MARGIN = 0.2

_MODEL = arena_mjcf(
    "point mass obstacle",
    f"""\
    <geom name="obstacle" type="cylinder" pos="{OBSTACLE[0]} {OBSTACLE[1]} .02"
          size="{OBSTACLE_RADIUS} .02" material="decoration"/>
    <geom name="goal" type="sphere" pos="{GOAL[0]} {GOAL[1]} .01" size="{GOAL_RADIUS}"
          material="target"/>
""",
    gear=GEAR,
    mass_radius=MASS_RADIUS,
    timestep=CONTROL_TIMESTEP,
)


class PointMassObstacle(base.Task):
    """Reach the goal at the far end without touching the obstacle in the middle.

    Observations (flattened by the library to one float32 ``"observation"`` of 6
    columns, in this order): ``"position"`` ``(x, y)`` of the mass, ``"to_goal"``
    the goal minus the position, and ``"velocity"`` ``(vx, vy)``. Nothing in them
    tells which side an expert will take.

    The reward is ``rewards.tolerance`` of the distance to the goal (1 within
    ``GOAL_RADIUS``, a long tail outside), and 0 at every step the mass touches the
    obstacle.

    Args:
        random: the task's random state or its integer seed, as for suite tasks.
    """

    def initialize_episode(self, physics: mujoco.Physics) -> None:
        """Places the mass at rest near the start, inside the symmetric zone."""
        physics.named.data.qpos["root_x"] = START_X + self.random.uniform(
            -START_X_SPREAD, START_X_SPREAD
        )
        physics.named.data.qpos["root_y"] = self.random.uniform(-START_Y_SPREAD, START_Y_SPREAD)
        physics.named.data.qvel[:] = 0.0
        super().initialize_episode(physics)

    def get_observation(self, physics: mujoco.Physics) -> collections.OrderedDict:
        """Position, goal-relative position and velocity of the mass."""
        position = physics.position().copy()
        obs = collections.OrderedDict()
        obs["position"] = position
        obs["to_goal"] = np.asarray(GOAL) - position
        obs["velocity"] = physics.velocity().copy()
        return obs

    def get_reward(self, physics: mujoco.Physics) -> float:
        """Closeness to the goal, zero while touching the obstacle."""
        x, y = physics.position()
        if math.hypot(x - OBSTACLE[0], y - OBSTACLE[1]) < _TOUCH_DISTANCE:
            return 0.0
        return float(
            rewards.tolerance(
                math.hypot(GOAL[0] - x, GOAL[1] - y),
                bounds=(0.0, GOAL_RADIUS),
                margin=_REWARD_MARGIN,
                sigmoid="long_tail",
            )
        )


@seeds_task_only
def build_point_mass_obstacle(seed: int | None = None) -> control.Environment:
    """Builds the ``point_mass_obstacle`` dm-control environment.

    Args:
        seed: the task seed (its start states); ``None`` for a random one.

    Returns:
        A ``control.Environment`` with episodes of ``EPISODE_STEPS`` steps.

    Example:
        >>> env = build_point_mass_obstacle(0)
        >>> list(env.reset().observation)
        ['position', 'to_goal', 'velocity']
    """
    return build_arena_environment(_MODEL, PointMassObstacle(random=seed), episode_steps=EPISODE_STEPS,
                                   control_timestep=CONTROL_TIMESTEP)


def obstacle_outcome(observations: torch.Tensor) -> dict[str, torch.Tensor]:
    """How episodes of ``point_mass_obstacle`` went, from their observations.

    Args:
        observations: ``[..., T, 6]`` flat observations of each episode's steps (the
            positions are columns ``POSITION``).

    Returns:
        A dict of ``[...]`` tensors:

        * ``"touched"``: bool, the mass touched the obstacle at some step.
        * ``"reached"``: bool, the mass came within ``GOAL_RADIUS`` of the goal at
          some step.
        * ``"success"``: bool, reached and never touched.
        * ``"side"``: int64, where the mass passed the obstacle: the sign of ``y``
          at its first step at or beyond the obstacle's ``x``, ``+1`` on the left
          (``y > 0``), ``-1`` on the right; ``0`` if it never got there or went
          through the obstacle (``|y|`` under the touching distance).

    Raises:
        ValueError: the observations are not ``[..., T, 6]``.

    Example:
        >>> import torch
        >>> x = torch.linspace(-0.22, 0.22, 50)
        >>> round_left = torch.stack([x, 0.12 * torch.cos(x / 0.22 * torch.pi / 2)], -1)
        >>> obs = torch.cat([round_left, torch.zeros(50, 4)], -1)
        >>> out = obstacle_outcome(obs)
        >>> bool(out["success"]), int(out["side"])
        (True, 1)
    """
    if observations.ndim < 2 or observations.shape[-1] != 6:
        raise ValueError(
            f"observations must be [..., T, 6], got shape {tuple(observations.shape)}"
        )
    position = observations[..., POSITION].to(torch.float64)
    obstacle = position.new_tensor(OBSTACLE)
    goal = position.new_tensor(GOAL)
    touched = (torch.linalg.vector_norm(position - obstacle, dim=-1) < _TOUCH_DISTANCE).any(-1)
    reached = (torch.linalg.vector_norm(position - goal, dim=-1) <= GOAL_RADIUS).any(-1)
    passed = position[..., 0] >= OBSTACLE[0]
    first = passed.to(torch.int64).argmax(-1, keepdim=True)
    y = (position[..., 1] - OBSTACLE[1]).gather(-1, first).squeeze(-1)
    beside = passed.any(-1) & (y.abs() >= _TOUCH_DISTANCE)
    side = torch.where(beside, torch.sign(y), torch.zeros_like(y)).to(torch.int64)
    return {"success": reached & ~touched, "side": side, "touched": touched, "reached": reached}


def obstacle_success(observations: torch.Tensor) -> torch.Tensor:
    """``True`` where an episode reached the goal without touching the obstacle."""
    return obstacle_outcome(observations)["success"]
