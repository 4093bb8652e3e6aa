"""Hand-designed controllers for the built-in tasks: pure functions of the observation."""

from torchrl_il.experts.scripted.cartpole import CartpoleBalanceController, CartpoleSwingupController
from torchrl_il.experts.scripted.pendulum import PendulumSwingupController
from torchrl_il.experts.scripted.point_mass import PointMassController
from torchrl_il.experts.scripted.reacher import ReacherController

__all__ = [
    "CartpoleBalanceController",
    "CartpoleSwingupController",
    "PendulumSwingupController",
    "PointMassController",
    "ReacherController",
]
