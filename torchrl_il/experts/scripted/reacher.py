"""Scripted expert for the dm-control ``reacher`` domain."""

import math

import torch

# Link lengths from dm_control/suite/reacher.xml: the hand body sits 0.12 from
# the shoulder and the finger body 0.12 from the wrist.
_UPPER_ARM = 0.12
_FOREARM = 0.12
# Wrist joint range in reacher.xml is +-160 degrees.
_WRIST_LIMIT = math.radians(160.0)


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    """Wraps angles to ``[-pi, pi]``."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))


class ReacherController:
    """Inverse-kinematics plus joint-space PD controller for the reacher.

    The observation is ``[position (2,), to_target (2,), velocity (2,)]``:
    shoulder and wrist angles, the world-frame vector from the finger to the
    target, and the joint velocities. Forward kinematics on the joint angles
    gives the finger position, hence the target position; analytic inverse
    kinematics gives the joint angles that put the finger on the target, and
    a saturating PD law drives the joints there. The reward is one while the
    finger touches the target, so the arm should get there fast and then stay.
    The defaults serve both the easy and the hard task: the joints settle
    exactly on the IK solution, so the small hard target needs no other gains.

    Args:
        kp: Proportional gains ``(shoulder, wrist)`` on the joint angle error.
        kd: Derivative gains ``(shoulder, wrist)`` on the joint velocities.
    """

    def __init__(
        self,
        *,
        kp: tuple[float, float] = (10.0, 4.0),
        kd: tuple[float, float] = (0.7, 0.1),
    ) -> None:
        self.kp = kp
        self.kd = kd

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Computes actions for a batch of observations.

        Args:
            observation: Flat observations of shape ``[..., 6]``.

        Returns:
            Float32 actions of shape ``[..., 2]`` in ``[-1, 1]``.
        """
        observation = observation.to(torch.float32)
        shoulder, wrist = observation[..., 0], observation[..., 1]
        to_target = observation[..., 2:4]
        velocity = observation[..., 4:6]

        elbow_angle = shoulder + wrist
        finger_x = _UPPER_ARM * torch.cos(shoulder) + _FOREARM * torch.cos(elbow_angle)
        finger_y = _UPPER_ARM * torch.sin(shoulder) + _FOREARM * torch.sin(elbow_angle)
        target_x = finger_x + to_target[..., 0]
        target_y = finger_y + to_target[..., 1]

        # Law of cosines; clamping keeps out-of-reach targets on the boundary
        # and keeps the wrist inside its joint range.
        cos_wrist = (target_x**2 + target_y**2 - _UPPER_ARM**2 - _FOREARM**2) / (
            2.0 * _UPPER_ARM * _FOREARM
        )
        wrist_mag = torch.acos(cos_wrist.clamp(-1.0, 1.0)).clamp(max=_WRIST_LIMIT)
        bearing = torch.atan2(target_y, target_x)

        # Two IK solutions (elbow up / down); take the one needing less motion.
        errors = []
        for sign in (1.0, -1.0):
            wrist_goal = sign * wrist_mag
            shoulder_goal = bearing - torch.atan2(
                _FOREARM * torch.sin(wrist_goal),
                _UPPER_ARM + _FOREARM * torch.cos(wrist_goal),
            )
            errors.append(
                torch.stack([_wrap(shoulder_goal - shoulder), wrist_goal - wrist], dim=-1)
            )
        cost = [e.abs().amax(dim=-1) for e in errors]
        error = torch.where((cost[0] <= cost[1]).unsqueeze(-1), errors[0], errors[1])

        kp = torch.tensor(self.kp, dtype=torch.float32)
        kd = torch.tensor(self.kd, dtype=torch.float32)
        action = kp * error - kd * velocity
        return action.clamp(-1.0, 1.0)
