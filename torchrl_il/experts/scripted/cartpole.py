"""Scripted experts for the dm-control ``cartpole`` domain (one pole).

The observation is ``[cart_position, cos(angle), sin(angle), cart_velocity,
angular_velocity]``, where ``angle`` is the pole's hinge angle, zero when the pole
points up and positive when its tip leans towards ``+x``. The action is the slider
force divided by 10 N.
"""

import torch

# Discrete-time LQR gains ``u = -K @ [x, angle, x_dot, angle_dot]`` for the upright
# equilibrium. The model ``(A, B)`` is a central finite-difference linearization
# (step 1e-5) of one 10 ms ``physics.step`` (RK4) of the suite's cartpole at
# ``qpos = qvel = ctrl = 0``; K solves the discrete Riccati equation
# (``scipy.linalg.solve_discrete_are``) with ``R = 1`` and the ``Q`` given.
# Q = diag(1, 1, 0.1, 0.1): a gentle regulator for starts close to upright.
_BALANCE_GAINS = (-0.9317243573, -6.3900740762, -1.0467836484, -1.6819407779)
# Q = diag(0.55, 1, 1.25, 0.1): more cart-velocity weight, to stop the cart that the
# swing-up leaves moving when the pole arrives near the top.
_SWINGUP_GAINS = (-0.6718089542, -8.7378570117, -1.4404382475, -2.3015447137)

# Pole energy terms, from the model: a 0.1 kg capsule of length 1 m hinged at one
# end, so the centre of mass is 0.5 m from the hinge and the inertia about the
# hinge is 0.00942459 + 0.1 * 0.5**2 kg m^2.
_POLE_INERTIA = 0.03442459
_POLE_MGL = 0.1 * 9.81 * 0.5


def _lqr(observation: torch.Tensor, gains: tuple[float, float, float, float]) -> torch.Tensor:
    position, cos, sin, velocity, angular_velocity = observation.unbind(-1)
    angle = torch.atan2(sin, cos)
    k_x, k_angle, k_v, k_w = gains
    return -(k_x * position + k_angle * angle + k_v * velocity + k_w * angular_velocity)


class CartpoleBalanceController:
    """LQR controller that keeps the pole upright and the cart at the centre.

    The balance task starts close to upright, where the linearized dynamics are
    accurate, so a linear state-feedback law is enough; its command decays to zero as
    the system settles, which the reward's control term favours.

    Args:
        gains: LQR gains on ``[x, angle, x_dot, angle_dot]``.
    """

    def __init__(self, *, gains: tuple[float, float, float, float] = _BALANCE_GAINS) -> None:
        self.gains = tuple(float(g) for g in gains)

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Computes actions for a batch of observations.

        Args:
            observation: Flat observations of shape ``[..., 5]``.

        Returns:
            Float32 actions of shape ``[..., 1]`` in ``[-1, 1]``.
        """
        action = _lqr(observation.to(torch.float32), self.gains)
        return action.clamp(-1.0, 1.0).unsqueeze(-1)


class CartpoleSwingupController:
    """Energy-pumping swing-up with cart centring, switching to LQR near the top.

    Away from the top the cart pumps energy into the pole: the cart's acceleration
    changes the pole energy ``E`` (zero when at rest upright) at a rate proportional to
    ``-u * angle_dot * cos(angle)``, so ``u = k_energy * (E - energy_target) *
    angle_dot * cos(angle)``, saturated at ``pump_limit``, drives ``E`` to its target. A
    slightly positive target gets the pole up sooner, and the LQR absorbs the excess.
    A PD term on the cart keeps it off the rails and near the centre, since the reward
    multiplies in a centring term. Once ``cos(angle)`` exceeds ``switch_cos`` the LQR
    catches the pole and brings the cart to rest at the centre.

    Args:
        k_energy: Gain of the energy-pumping law.
        energy_target: Pole energy (J) the pumping aims for; upright at rest is 0.
        pump_limit: Saturation of the pumping term, leaving room for centring.
        k_position: Cart-position gain while swinging up.
        k_velocity: Cart-velocity gain while swinging up.
        switch_cos: ``cos(angle)`` above which the LQR takes over.
        gains: LQR gains on ``[x, angle, x_dot, angle_dot]``.
    """

    def __init__(
        self,
        *,
        k_energy: float = 35.0,
        energy_target: float = 0.15,
        pump_limit: float = 0.95,
        k_position: float = 0.9,
        k_velocity: float = 0.27,
        switch_cos: float = 0.7,
        gains: tuple[float, float, float, float] = _SWINGUP_GAINS,
    ) -> None:
        self.k_energy = k_energy
        self.energy_target = energy_target
        self.pump_limit = pump_limit
        self.k_position = k_position
        self.k_velocity = k_velocity
        self.switch_cos = switch_cos
        self.gains = tuple(float(g) for g in gains)

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Computes actions for a batch of observations.

        Args:
            observation: Flat observations of shape ``[..., 5]``.

        Returns:
            Float32 actions of shape ``[..., 1]`` in ``[-1, 1]``.
        """
        observation = observation.to(torch.float32)
        position, cos, _, velocity, angular_velocity = observation.unbind(-1)
        energy = 0.5 * _POLE_INERTIA * angular_velocity**2 + _POLE_MGL * (cos - 1.0)
        pump = self.k_energy * (energy - self.energy_target) * angular_velocity * cos
        pump = pump.clamp(-self.pump_limit, self.pump_limit)
        swing = pump - self.k_position * position - self.k_velocity * velocity
        action = torch.where(cos > self.switch_cos, _lqr(observation, self.gains), swing)
        return action.clamp(-1.0, 1.0).unsqueeze(-1)
