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

    The controller steers with half the action range (``authority``; the task's
    actuators have twice the suite's gear), so that its labels are not on the bounds,
    where a tanh-squashed Gaussian would put its mode at the heavier end and so pick
    a side rather than average the two. From the start it accelerates to ``cruise``
    along ``x`` and, once a side is chosen, moves at full lateral strength towards
    the passing line ``y = side * pass_y``; past ``pass_x`` it heads for the goal.
    The mass starts at rest close enough to the obstacle that the expert clears it
    by about 1 cm: 4 steps of hesitation at the start (no lateral command) make it
    touch the obstacle in about half of the episodes, 6 steps in all of them. This
    is the crash of the mean action: the average of the two sides' commands has no
    lateral part.

    Args:
        action_spec: the task's action spec.

    Keyword Args:
        seed: seeds the expert's ``torch.Generator`` (its coins).
        zone: half-width of the symmetric zone around the axis, in metres.
        decide_x: from this ``x`` on, a coin picks the side (before it, on the axis,
            the expert keeps to the axis); the default decides at the start.
        cruise: forward speed (m/s).
        kp: proportional gain on the position error.
        kd: derivative gain on the velocity.
        kv: gain on the forward speed error.
        pass_y: distance from the axis at which the obstacle is passed.
        pass_x: past this ``x`` the expert heads for the goal.
        authority: the fraction of the action range the expert uses.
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
        decide_x: float = -1.0,
        cruise: float = 0.2,
        kp: float = 20.0,
        kd: float = 2.0,
        kv: float = 20.0,
        pass_y: float = 0.12,
        pass_x: float = 0.04,
        authority: float = 0.5,
        observation_key: str = keys.OBSERVATION,
        action_key: str = keys.EXPERT_ACTION,
    ) -> None:
        if zone <= 0:
            raise ValueError(f"zone must be positive, got {zone}")
        super().__init__(action_spec, observation_key=observation_key, action_key=action_key)
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self.zone = zone
        self.decide_x = decide_x
        self.cruise = cruise
        self.kp = kp
        self.kd = kd
        self.kv = kv
        self.pass_y = pass_y
        self.pass_x = pass_x
        if not 0 < authority <= 1:
            raise ValueError(f"authority must be in (0, 1], got {authority}")
        self.authority = authority

    def side(self, observation: torch.Tensor, held: torch.Tensor) -> torch.Tensor:
        """The side of each state, ``[..., 1]``: ``+1`` / ``-1``, or 0 before the decision.

        Off the axis (``|y| >= zone``) it is ``sign(y)``. On the axis it is the side
        held from an earlier step or, from ``decide_x`` on where none is held, a
        fair coin; before ``decide_x`` on the axis no side is chosen yet (0).
        """
        y = observation[..., POSITION][..., 1:] - OBSTACLE[1]
        x = observation[..., POSITION][..., :1]
        # Drawn on the CPU generator for the whole batch, then moved: the same seed
        # gives the same coins whatever device the observations are on.
        coin = torch.rand(y.shape, generator=self.generator).to(y.device) < 0.5
        coin = torch.where(coin, 1.0, -1.0).to(y.dtype)
        coin = torch.where(x >= self.decide_x, coin, torch.zeros_like(coin))
        inside = torch.where(held != 0, held.to(y.dtype), coin)
        return torch.where(y.abs() >= self.zone, torch.sign(y), inside)

    def act(self, observation, state):
        observation = observation.to(torch.float32)
        side = self.side(observation, state["side"])
        position = observation[..., POSITION]
        velocity = observation[..., VELOCITY]
        x, y = position[..., :1], position[..., 1:] - OBSTACLE[1]
        vx, vy = velocity[..., :1], velocity[..., 1:]
        forward = self.kv * (self.cruise - vx)
        # On the axis before the decision: keep to the axis; once a side is chosen:
        # full lateral command towards the passing line on that side.
        lateral = torch.where(side == 0, -self.kp * y - self.kd * vy,
                              self.kp * (side * self.pass_y - y) - self.kd * vy)
        action = torch.cat([forward, lateral], -1)
        to_goal = self.kp * (position.new_tensor(GOAL) - position) - self.kd * velocity
        action = torch.where(x > self.pass_x, to_goal, action)
        return self.authority * action.clamp(-1.0, 1.0), {"side": side.to(torch.float32)}
