"""Scripted expert for ``point_mass_obstacle``: round the obstacle on a coin's side."""

from __future__ import annotations

import torch
from torchrl.data import TensorSpec

from torchrl_il import keys
from torchrl_il.envs.point_mass_obstacle import GOAL, OBSTACLE, POSITION, VELOCITY
from torchrl_il.experts.base import Expert

__all__ = ["PointMassObstacleExpert"]


class PointMassObstacleExpert(Expert):
    """Goes round the obstacle on the left or the right, with equal probability.

    The side is ``+1`` (left, ``y > 0``) or ``-1`` (right). Outside the symmetric zone
    ``|y - y_obstacle| < zone`` it is ``sign(y - y_obstacle)``, a pure function of
    the state, so as a labeller of a learner's states it never steers against the
    side the learner already took. Inside the zone it is the side held in the
    expert's state (``("expert_state", "side")``, 0 = none yet) and, where none is
    held, a fair coin from the expert's own generator, which does not look at the
    observation. The side in use is held from step to step and the state is
    cleared where ``"is_init"`` is set, so each episode of each environment draws
    its own coin once, at its first step. The coin is part of the expert, not
    exploration: it is drawn in every interaction mode.

    The controller is a saturated PD law towards a waypoint. Before the mass is
    past ``pass_x``, the waypoint is at ``y = side * pass_y`` (beside the obstacle)
    and, until the mass is ``clear_y`` aside, at ``x = wait_x`` (short of the
    obstacle): the lateral command starts at full strength, so the mass leaves the
    symmetric zone within a few steps and only then advances. Past ``pass_x`` the
    waypoint is the goal. On the task's start states it reaches the goal in about
    140 of the 250 steps, passing the obstacle's edge with about 7 cm to spare.

    Args:
        action_spec: the task's action spec.

    Keyword Args:
        seed: seeds the expert's ``torch.Generator`` (its coins).
        zone: half-width of the symmetric zone around the axis, in metres.
        kp: proportional gain on the waypoint error.
        kd: derivative gain on the velocity.
        pass_y: distance from the axis at which the obstacle is passed.
        clear_y: distance from the axis from which the mass advances past ``wait_x``.
        wait_x: where the mass waits (in ``x``) until it is ``clear_y`` aside.
        pass_x: past this ``x`` the expert heads for the goal.
        observation_key: the entry read.
        action_key: the entry written; ``"action"`` to act.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> env = make_env("point_mass_obstacle", num_envs=4)
        >>> expert = make_expert("point_mass_obstacle", action_spec=env.action_spec, seed=0)
        >>> env = env.append_transform(expert.make_primer())
        >>> td = expert(env.reset())
        >>> td["next", "expert_state", "side"].abs().squeeze(-1).tolist()
        [1.0, 1.0, 1.0, 1.0]
    """

    state_shapes = {"side": ((1,), torch.float32)}

    def __init__(
        self,
        action_spec: TensorSpec,
        *,
        seed: int = 0,
        zone: float = 0.005,
        kp: float = 20.0,
        kd: float = 2.0,
        pass_y: float = 0.15,
        clear_y: float = 0.1,
        wait_x: float = -0.13,
        pass_x: float = 0.06,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.EXPERT_ACTION,
    ) -> None:
        if zone <= 0:
            raise ValueError(f"zone must be positive, got {zone}")
        super().__init__(action_spec, observation_key=observation_key, action_key=action_key)
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self.zone = zone
        self.kp = kp
        self.kd = kd
        self.pass_y = pass_y
        self.clear_y = clear_y
        self.wait_x = wait_x
        self.pass_x = pass_x

    def side(self, observation: torch.Tensor, held: torch.Tensor) -> torch.Tensor:
        """The side ``+1`` / ``-1`` of each state, ``[..., 1]``; a coin in the zone where none is held."""
        y = observation[..., POSITION][..., 1:] - OBSTACLE[1]
        # Drawn on the CPU generator for the whole batch, then moved: the same seed
        # gives the same coins whatever device the observations are on.
        coin = torch.rand(y.shape, generator=self.generator).to(y.device) < 0.5
        coin = torch.where(coin, 1.0, -1.0).to(y.dtype)
        inside = torch.where(held != 0, held.to(y.dtype), coin)
        return torch.where(y.abs() >= self.zone, torch.sign(y), inside)

    def act(self, observation, state):
        observation = observation.to(torch.float32)
        side = self.side(observation, state["side"])
        position = observation[..., POSITION]
        velocity = observation[..., VELOCITY]
        x = position[..., :1]
        aside = side * (position[..., 1:] - OBSTACLE[1]) >= self.clear_y
        waypoint_x = torch.where(
            aside, torch.full_like(x, self.pass_x + 0.04), torch.full_like(x, self.wait_x)
        )
        waypoint = torch.cat([waypoint_x, OBSTACLE[1] + side * self.pass_y], -1)
        waypoint = torch.where(x > self.pass_x, position.new_tensor(GOAL), waypoint)
        action = self.kp * (waypoint - position) - self.kd * velocity
        return action.clamp(-1.0, 1.0), {"side": side.to(torch.float32)}
