"""Batch forms of dm-control tasks: the reward and observation of N environments in one numpy pass.

Stepping a dm-control suite task costs more in its Python reward and observation
code than in the physics: on cartpole, ``task.get_reward`` takes about 70 us
(four calls of ``rewards.tolerance`` on scalars, named indexing) against 20 us for
``physics.step``. A batch form computes the same quantities for a whole batch of
environments of one task from their stacked MuJoCo state, with the same numpy
operations in the same order, so that every value is bit-for-bit the task's own
(``tests/envs/test_batch_forms.py`` checks this on every task that has one).

:class:`~torchrl_il.envs.BatchedDMControlEnv` uses the form of its task when there is
one (:func:`batch_form`) and the task's own methods otherwise. A form reads only the
physics; the tasks it covers compute their reward and observation from the physics
alone (no state of their own), which is what makes the batch form exact.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from dm_control.rl import control
from dm_control.suite import cartpole, pendulum, point_mass, reacher
from dm_control.utils import rewards

__all__ = ["BatchForm", "batch_form", "register_batch_form"]

# Columns of a body's row-major 3x3 orientation in data.xmat.
_XZ, _ZZ = 2, 8


def _tolerance(x: np.ndarray, lower, upper, margin, sigmoid: str = "gaussian",
               value_at_margin: float = 0.1) -> np.ndarray:
    """``rewards.tolerance`` with bounds and margin that may be arrays (one per environment).

    The body of dm-control's function, in its order, without the scalar checks that
    an array argument cannot pass.
    """
    in_bounds = np.logical_and(lower <= x, x <= upper)
    distance = np.where(x < lower, lower - x, x - upper) / margin
    return np.where(in_bounds, 1.0, rewards._sigmoids(distance, value_at_margin, sigmoid))  # noqa: SLF001


def _in_bounds(x: np.ndarray, lower, upper) -> np.ndarray:
    """``rewards.tolerance(x, (lower, upper))`` with no margin: 1 inside the bounds, 0 outside."""
    return np.where(np.logical_and(lower <= x, x <= upper), 1.0, 0.0)


def _norms(vectors: np.ndarray) -> np.ndarray:
    # np.linalg.norm of each row, as the tasks compute it: sqrt(x.dot(x)). The dot
    # product is taken row by row, so that BLAS sums each row as it does for one.
    return np.sqrt(np.array([row.dot(row) for row in vectors]))


class BatchForm:
    """The reward and observation of a batch of environments of one task, from their physics.

    Subclasses read what they need from the environments' MuJoCo arrays (views held
    from construction on, valid while the physics objects live) and implement
    :meth:`observe` and :meth:`reward`.

    Args:
        envs: the batch's ``control.Environment`` objects, all of the same task.
        layout: ``{entry: columns}`` of the flat observation.
    """

    def __init__(self, envs: list[control.Environment], layout: dict[str, slice]) -> None:
        self.num_envs = len(envs)
        self.layout = layout
        data = [env.physics.data for env in envs]
        self._views = {name: [getattr(d, name) for d in data] for name in ("qpos", "qvel", "ctrl", "xmat", "geom_xpos")}
        self._views["geom_size"] = [env.physics.model.geom_size for env in envs]
        self._stacked: dict[str, np.ndarray] = {}

    def refresh(self) -> None:
        """Forgets the stacked arrays: the physics has moved (call once per step, before reading)."""
        self._stacked.clear()

    def _stack(self, name: str) -> np.ndarray:
        # Stacked once per step, however many of reward and observe read it.
        value = self._stacked.get(name)
        if value is None:
            value = self._stacked[name] = np.stack(self._views[name])
        return value

    def qpos(self) -> np.ndarray:
        return self._stack("qpos")

    def qvel(self) -> np.ndarray:
        return self._stack("qvel")

    def ctrl(self) -> np.ndarray:
        return self._stack("ctrl")

    def xmat(self) -> np.ndarray:
        return self._stack("xmat")

    def geom_xpos(self) -> np.ndarray:
        return self._stack("geom_xpos")

    def geom_size(self) -> np.ndarray:
        return self._stack("geom_size")

    def observe(self, out: np.ndarray) -> None:
        """Writes each environment's flat observation into its row of ``out`` (float64)."""
        raise NotImplementedError

    def reward(self) -> np.ndarray:
        """Each environment's reward, float64 ``[num_envs]``."""
        raise NotImplementedError


class _CartpoleForm(BatchForm):
    # dm_control.suite.cartpole.Balance (balance and swing-up, smooth or sparse).
    def __init__(self, envs, layout) -> None:
        super().__init__(envs, layout)
        self.sparse = envs[0].task._sparse
        if any(env.task._sparse != self.sparse for env in envs):
            raise _NoForm
        model = envs[0].physics.model
        self.slider = int(model.jnt_qposadr[model.name2id("slider", "joint")])

    def observe(self, out: np.ndarray) -> None:
        xmat = self.xmat()
        poles = xmat[:, 2:][:, :, [_ZZ, _XZ]].reshape(self.num_envs, -1)
        out[:, self.layout["position"]] = np.concatenate([self.qpos()[:, self.slider, None], poles], axis=1)
        out[:, self.layout["velocity"]] = self.qvel()

    def reward(self) -> np.ndarray:
        cart = self.qpos()[:, self.slider]
        cosine = self.xmat()[:, 2:, _ZZ]
        if self.sparse:
            cart_in_bounds = _in_bounds(cart, *cartpole.Balance._CART_RANGE)
            angle_in_bounds = _in_bounds(cosine, *cartpole.Balance._ANGLE_COSINE_RANGE).prod(-1)
            return cart_in_bounds * angle_in_bounds
        upright = (cosine + 1) / 2
        centered = rewards.tolerance(cart, margin=2)
        centered = (1 + centered) / 2
        small_control = rewards.tolerance(self.ctrl(), margin=1, value_at_margin=0, sigmoid="quadratic")[:, 0]
        small_control = (4 + small_control) / 5
        small_velocity = rewards.tolerance(self.qvel()[:, 1:], margin=5).min(-1)
        small_velocity = (1 + small_velocity) / 2
        return upright.mean(-1) * small_control * small_velocity * centered


class _PendulumForm(BatchForm):
    # dm_control.suite.pendulum.SwingUp.
    def __init__(self, envs, layout) -> None:
        super().__init__(envs, layout)
        model = envs[0].physics.model
        self.pole = int(model.name2id("pole", "body"))
        self.hinge = int(model.jnt_dofadr[model.name2id("hinge", "joint")])

    def observe(self, out: np.ndarray) -> None:
        out[:, self.layout["orientation"]] = self.xmat()[:, self.pole][:, [_ZZ, _XZ]]
        out[:, self.layout["velocity"]] = self.qvel()[:, self.hinge, None]

    def reward(self) -> np.ndarray:
        return _in_bounds(self.xmat()[:, self.pole, _ZZ], pendulum._COSINE_BOUND, 1)


class _ReacherForm(BatchForm):
    # dm_control.suite.reacher.Reacher (easy and hard).
    def __init__(self, envs, layout) -> None:
        super().__init__(envs, layout)
        model = envs[0].physics.model
        self.target = int(model.name2id("target", "geom"))
        self.finger = int(model.name2id("finger", "geom"))

    def _finger_to_target(self) -> np.ndarray:
        xpos = self.geom_xpos()
        return xpos[:, self.target, :2] - xpos[:, self.finger, :2]

    def observe(self, out: np.ndarray) -> None:
        out[:, self.layout["position"]] = self.qpos()
        out[:, self.layout["to_target"]] = self._finger_to_target()
        out[:, self.layout["velocity"]] = self.qvel()

    def reward(self) -> np.ndarray:
        size = self.geom_size()
        radii = size[:, self.target, 0] + size[:, self.finger, 0]
        return _in_bounds(_norms(self._finger_to_target()), 0, radii)


class _PointMassForm(BatchForm):
    # dm_control.suite.point_mass.PointMass.
    def __init__(self, envs, layout) -> None:
        super().__init__(envs, layout)
        model = envs[0].physics.model
        self.target = int(model.name2id("target", "geom"))
        self.mass = int(model.name2id("pointmass", "geom"))

    def observe(self, out: np.ndarray) -> None:
        out[:, self.layout["position"]] = self.qpos()
        out[:, self.layout["velocity"]] = self.qvel()

    def reward(self) -> np.ndarray:
        target_size = self.geom_size()[:, self.target, 0]
        xpos = self.geom_xpos()
        distance = _norms(xpos[:, self.target] - xpos[:, self.mass])
        near_target = _tolerance(distance, 0, target_size, target_size)
        control_reward = rewards.tolerance(self.ctrl(), margin=1, value_at_margin=0, sigmoid="quadratic").mean(-1)
        small_control = (control_reward + 4) / 5
        return near_target * small_control


class _NoForm(Exception):
    """The environments' tasks are of a covered kind but configured apart."""


_FORMS: dict[type, Callable[..., BatchForm]] = {
    cartpole.Balance: _CartpoleForm,
    pendulum.SwingUp: _PendulumForm,
    reacher.Reacher: _ReacherForm,
    point_mass.PointMass: _PointMassForm,
}


def register_batch_form(task_type: type, form: Callable[..., BatchForm]) -> None:
    """Registers the batch form of a task class (``form(envs, layout) -> BatchForm``).

    Its reward and observation must be bit-for-bit those of the task's own methods,
    which a test should check (see ``tests/envs/test_batch_forms.py``).
    """
    _FORMS[task_type] = form


def batch_form(envs: list[control.Environment], layout: dict[str, slice]) -> BatchForm | None:
    """The batch form of these environments' task, or ``None`` when it has none.

    Only the exact task classes registered are covered (a subclass may compute its
    reward differently), and only when every environment runs the same class.

    Example:
        >>> from dm_control import suite
        >>> envs = [suite.load("cartpole", "swingup", task_kwargs={"random": s}) for s in range(2)]
        >>> type(batch_form(envs, {"position": slice(0, 3), "velocity": slice(3, 5)})).__name__
        '_CartpoleForm'
    """
    kind = type(envs[0].task)
    if kind not in _FORMS or any(type(env.task) is not kind for env in envs):
        return None
    try:
        return _FORMS[kind](envs, layout)
    except _NoForm:
        return None
