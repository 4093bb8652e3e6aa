"""Hand-designed experts for the built-in tasks.

Most are controllers, pure functions of the observation; the experts of
``point_mass_obstacle`` and ``point_mass_cue`` are :class:`~torchrl_il.experts.Expert`
subclasses with a coin, and the remembered cue, in their state.
"""

from torchrl_il.experts.scripted.cartpole import CartpoleBalanceController, CartpoleSwingupController
from torchrl_il.experts.scripted.gym_pendulum import GymPendulumController
from torchrl_il.experts.scripted.pendulum import PendulumSwingupController
from torchrl_il.experts.scripted.point_mass import PointMassController
from torchrl_il.experts.scripted.point_mass_cue import PointMassCueExpert
from torchrl_il.experts.scripted.point_mass_obstacle import PointMassObstacleExpert
from torchrl_il.experts.scripted.reacher import ReacherController

__all__ = [
    "CartpoleBalanceController",
    "CartpoleSwingupController",
    "GymPendulumController",
    "PendulumSwingupController",
    "PointMassController",
    "PointMassCueExpert",
    "PointMassObstacleExpert",
    "ReacherController",
]
