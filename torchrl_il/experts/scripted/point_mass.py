"""Scripted expert for the dm-control ``point_mass`` domain."""

import torch


class PointMassController:
    """PD controller that drives the point mass to the target and holds it.

    The observation is ``[position (2,), velocity (2,)]``: the slide-joint
    positions and velocities of the mass. The target sits at the origin, so
    the position is also the offset from the target. The reward is
    ``near_target * (4 + control_reward) / 5``, so the mass should reach the
    target quickly (full actuation, since damping caps its speed) and then
    stay there with near-zero control. A stiff, slightly damped PD law does
    both: it saturates far away and its command decays to zero as the mass
    settles on the target.

    Args:
        kp: Proportional gain on the position error.
        kd: Derivative gain on the velocity.
    """

    def __init__(self, *, kp: float = 50.0, kd: float = 5.0) -> None:
        self.kp = kp
        self.kd = kd

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Computes actions for a batch of observations.

        Args:
            observation: Flat observations of shape ``[..., 4]``.

        Returns:
            Float32 actions of shape ``[..., 2]`` in ``[-1, 1]``.
        """
        observation = observation.to(torch.float32)
        position = observation[..., 0:2]
        velocity = observation[..., 2:4]
        action = -self.kp * position - self.kd * velocity
        return action.clamp(-1.0, 1.0)
