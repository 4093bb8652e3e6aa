"""Hand-designed experts for the built-in tasks.

Most are controllers, pure functions of the observation; the expert of
``point_mass_obstacle`` is an :class:`~torchrl_il.experts.Expert` with a coin in its state.
"""

from torchrl_il.experts.scripted.cartpole import CartpoleBalanceController, CartpoleSwingupController
from torchrl_il.experts.scripted.pendulum import PendulumSwingupController
from torchrl_il.experts.scripted.point_mass import PointMassController
from torchrl_il.experts.scripted.point_mass_obstacle import PointMassObstacleExpert
from torchrl_il.experts.scripted.reacher import ReacherController

__all__ = [
    "CartpoleBalanceController",
    "CartpoleSwingupController",
    "PendulumSwingupController",
    "PointMassController",
    "PointMassObstacleExpert",
    "ReacherController",
]
