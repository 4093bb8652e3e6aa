"""Scripted expert for the dm-control ``pendulum`` domain."""

import torch

# From the model: a 1 kg point-like bob (a sphere of radius 0.05 m, inertia 0.001
# kg m^2 about its centre) 0.5 m from the hinge, on a massless pole.
_INERTIA = 1.0 * 0.5**2 + 0.001
_MGL = 1.0 * 9.81 * 0.5


class PendulumSwingupController:
    """Energy-pumping swing-up blended smoothly into a PD catch near the top.

    The observation is ``[cos(angle), sin(angle), angular_velocity]`` with ``angle``
    zero when the pole points up. The torque limit (1 N m) is a fifth of the largest
    gravity torque, so the pole has to be swung up over several swings. The pumping
    torque is ``tanh(k_energy * (energy_target - E) * angular_velocity)``, where ``E``
    is the pole energy (zero when at rest upright): close to full torque along the
    motion while energy is missing, fading as ``E`` reaches its target. The reward
    only counts steps within 8 degrees of upright, so near the top a stiff PD law on
    the angle holds the pole there. The two laws are mixed with the weight
    ``sigmoid((cos(angle) - blend_cos) / blend_width)`` and the sum is saturated with
    ``tanh``, so the action is a smooth function of the observation (no switch and no
    hard clipping), which a learner imitates far more easily.

    Args:
        k_energy: Gain of the energy-pumping law.
        energy_target: Pole energy (J) the pumping aims for; upright at rest is 0.
        blend_cos: ``cos(angle)`` at which both laws weigh one half.
        blend_width: Width, in ``cos(angle)``, of the sigmoid blend.
        kp: Proportional gain of the PD law on the angle.
        kd: Derivative gain of the PD law on the angular velocity.
    """

    def __init__(
        self,
        *,
        k_energy: float = 2.0,
        energy_target: float = 0.0,
        blend_cos: float = 0.9,
        blend_width: float = 0.05,
        kp: float = 10.7,
        kd: float = 1.9,
    ) -> None:
        self.k_energy = k_energy
        self.energy_target = energy_target
        self.blend_cos = blend_cos
        self.blend_width = blend_width
        self.kp = kp
        self.kd = kd

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Computes actions for a batch of observations.

        Args:
            observation: Flat observations of shape ``[..., 3]``.

        Returns:
            Float32 actions of shape ``[..., 1]`` in ``[-1, 1]``.
        """
        cos, sin, angular_velocity = observation.to(torch.float32).unbind(-1)
        energy = 0.5 * _INERTIA * angular_velocity**2 + _MGL * (cos - 1.0)
        pump = torch.tanh(self.k_energy * (self.energy_target - energy) * angular_velocity)
        catch = -self.kp * torch.atan2(sin, cos) - self.kd * angular_velocity
        weight = torch.sigmoid((cos - self.blend_cos) / self.blend_width)
        action = weight * torch.tanh(catch) + (1.0 - weight) * pump
        return action.unsqueeze(-1)
