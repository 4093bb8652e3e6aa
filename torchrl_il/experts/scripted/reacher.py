"""Scripted expert for the dm-control ``reacher`` domain."""

import torch

# Link lengths from dm_control/suite/reacher.xml: the hand body sits 0.12 from
# the shoulder and the finger body 0.12 from the wrist.
_UPPER_ARM = 0.12
_FOREARM = 0.12


class ReacherController:
    """Cartesian PD through the Jacobian transpose, with a tanh squash.

    The observation is ``[position (2,), to_target (2,), velocity (2,)]``:
    shoulder and wrist angles, the world-frame vector ``e`` from the finger
    to the target, and the joint velocities ``qdot``. A spring pulling the
    finger towards the target, mapped to joint torques by the transpose of the
    finger Jacobian ``J(q)``, plus joint damping, gives

        ``action = tanh(J(q)^T (kp * e) - kd * qdot)``.

    ``J`` is built from sine and cosine of the joint angles, so the law is
    periodic in the angles and needs no angle wrapping, no inverse kinematics
    and no choice between the elbow-up and elbow-down solutions: it is a
    smooth function of the observation (Lipschitz with a moderate constant,
    about ``kp * 0.24`` per metre of ``e``), and ``tanh`` saturates it
    smoothly rather than by clipping. That is what makes it a target a
    behavioural-cloning network can fit; the earlier inverse-kinematics
    controller, with its branch choice and wrapped shoulder error, was a
    discontinuous, mostly bang-bang map that BC could not imitate.

    The reward is one while the finger touches the target, so the arm should
    get there fast and then stay. The planar arm feels no gravity and only
    tiny joint damping, so the spring settles the finger exactly on the
    target with any positive ``kp`` (which also serves the small hard-task
    target); ``kp`` trades speed (return) against steepness. The
    Jacobian-transpose singularity (arm stretched or folded, target along the
    arm) is unstable and the arm leaves it within a few steps, which costs
    little return, so it gets no special treatment. Actions are unsaturated
    (``|a| < 0.99``) on more than 99% of expert steps.

    Args:
        kp: Cartesian stiffness on ``to_target`` (per metre, in action units
            per metre of finger-target lever); tuned on reacher easy/hard.
        kd: Joint damping gains ``(shoulder, wrist)`` on the velocities.
    """

    def __init__(
        self,
        *,
        kp: float = 100.0,
        kd: tuple[float, float] = (0.1, 0.03),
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
        forearm_x = _FOREARM * torch.cos(elbow_angle)
        forearm_y = _FOREARM * torch.sin(elbow_angle)
        finger_x = _UPPER_ARM * torch.cos(shoulder) + forearm_x
        finger_y = _UPPER_ARM * torch.sin(shoulder) + forearm_y

        # J = [[-finger_y, -forearm_y], [finger_x, forearm_x]]; J^T f is the
        # planar cross product of each joint's lever arm with the force f.
        force_x = self.kp * to_target[..., 0]
        force_y = self.kp * to_target[..., 1]
        torque = torch.stack(
            [
                finger_x * force_y - finger_y * force_x,
                forearm_x * force_y - forearm_y * force_x,
            ],
            dim=-1,
        )
        kd = torch.tensor(self.kd, dtype=torch.float32, device=observation.device)
        return torch.tanh(torque - kd * velocity).clamp(-1.0, 1.0)
