"""Scripted expert for the dm-control ``pendulum`` domain, and the swing-up law it shares."""

import torch

__all__ = ["EnergySwingupController", "PendulumSwingupController"]


class EnergySwingupController:
    """Energy-pumping swing-up blended smoothly into a PD catch near the top.

    The observation is ``[cos(angle), sin(angle), angular_velocity]`` with ``angle``
    zero when the pole points up. With ``E = inertia * angular_velocity**2 / 2 +
    gravity_torque * (cos(angle) - 1)``, the pole energy (zero at rest upright), the
    pumping torque is ``max_torque * tanh(k_energy * (energy_target - E) *
    angular_velocity)``: close to full torque along the motion while energy is missing,
    fading as ``E`` reaches its target. Near the top a stiff PD law on the angle,
    saturated as ``max_torque * tanh(pd / max_torque)``, holds the pole there. The two
    laws are mixed with the weight ``sigmoid((cos(angle) - blend_cos) / blend_width)``,
    so the action is a smooth function of the observation (no switch and no hard
    clipping), which a learner imitates far more easily.

    A pendulum model subclasses it with its ``inertia`` (kg m^2), ``gravity_torque``
    (``m g l``, N m) and ``max_torque`` (N m), and its own gains as defaults.

    Args:
        k_energy: Gain of the energy-pumping law.
        energy_target: Pole energy (J) the pumping aims for; upright at rest is 0.
        blend_cos: ``cos(angle)`` at which both laws weigh one half.
        blend_width: Width, in ``cos(angle)``, of the sigmoid blend.
        kp: Proportional gain of the PD law on the angle.
        kd: Derivative gain of the PD law on the angular velocity.
    """

    inertia: float
    gravity_torque: float
    max_torque: float = 1.0

    def __init__(self, *, k_energy: float, energy_target: float, blend_cos: float, blend_width: float,
                 kp: float, kd: float) -> None:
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
            Float32 actions of shape ``[..., 1]`` in ``[-max_torque, max_torque]``.
        """
        cos, sin, angular_velocity = observation.to(torch.float32).unbind(-1)
        energy = 0.5 * self.inertia * angular_velocity**2 + self.gravity_torque * (cos - 1.0)
        pump = self.max_torque * torch.tanh(self.k_energy * (self.energy_target - energy) * angular_velocity)
        catch = self.max_torque * torch.tanh(
            (-self.kp * torch.atan2(sin, cos) - self.kd * angular_velocity) / self.max_torque
        )
        weight = torch.sigmoid((cos - self.blend_cos) / self.blend_width)
        return (weight * catch + (1.0 - weight) * pump).unsqueeze(-1)


class PendulumSwingupController(EnergySwingupController):
    """The swing-up of :class:`EnergySwingupController` on dm-control's pendulum.

    From the model: a 1 kg point-like bob (a sphere of radius 0.05 m, inertia 0.001
    kg m^2 about its centre) 0.5 m from the hinge, on a massless pole. The torque limit
    (1 N m) is a fifth of the largest gravity torque, so the pole has to be swung up
    over several swings. The reward only counts steps within 8 degrees of upright,
    hence the stiff catch.

    Example:
        >>> controller = PendulumSwingupController()
        >>> controller(torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 1.0]])).shape
        torch.Size([2, 1])
    """

    inertia = 1.0 * 0.5**2 + 0.001
    gravity_torque = 1.0 * 9.81 * 0.5
    max_torque = 1.0

    def __init__(self, *, k_energy: float = 2.0, energy_target: float = 0.0, blend_cos: float = 0.9,
                 blend_width: float = 0.05, kp: float = 10.7, kd: float = 1.9) -> None:
        super().__init__(k_energy=k_energy, energy_target=energy_target, blend_cos=blend_cos,
                         blend_width=blend_width, kp=kp, kd=kd)
