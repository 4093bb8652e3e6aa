"""Action repeat for dm-control tasks: one agent step is ``repeat`` control steps.

The repeat lives in the task's builder, so every path that builds the task (the
single TorchRL env, the batched collection env, evaluation, every algorithm) sees
the same environment: observations every ``repeat`` control steps, the rewards of
the ``repeat`` steps summed, and ``1000 / repeat`` agent steps per episode, so an
episode's return is on the same 0-1000 scale as without a repeat.
"""

from __future__ import annotations

from collections.abc import Callable

from dm_control.rl import control

from torchrl_il.envs.registry import load_suite, seeds_task_only

__all__ = ["RepeatedActionTask", "repeated_suite_builder"]


class RepeatedActionTask(control.Task):
    """Wraps a dm-control task so that each action is applied for ``repeat`` control steps.

    ``control.Environment.step`` runs ``before_step``, the physics, ``after_step``
    and ``get_reward`` once; this task runs the remaining ``repeat - 1`` control steps
    inside ``after_step`` and returns the sum of the ``repeat`` rewards. The wrapped
    task's termination is checked after the last of them (the locomotion tasks
    never terminate).

    Args:
        task: the dm-control task to wrap.
        repeat: control steps per agent step, at least 1.
        n_sub_steps: physics steps per control step of the environment being wrapped.
    """

    def __init__(self, task: control.Task, repeat: int, n_sub_steps: int) -> None:
        if repeat < 1:
            raise ValueError(f"action repeat must be at least 1, got {repeat}")
        self._task = task
        self._repeat = repeat
        self._n_sub_steps = n_sub_steps
        self._action = None
        self._reward = 0.0

    @property
    def task(self) -> control.Task:
        return self._task

    @property
    def random(self):
        return self._task.random

    def initialize_episode(self, physics) -> None:
        self._task.initialize_episode(physics)

    def before_step(self, action, physics) -> None:
        self._action = action
        self._task.before_step(action, physics)

    def after_step(self, physics) -> None:
        self._task.after_step(physics)
        reward = self._task.get_reward(physics)
        for _ in range(self._repeat - 1):
            self._task.before_step(self._action, physics)
            physics.step(self._n_sub_steps)
            self._task.after_step(physics)
            reward += self._task.get_reward(physics)
        self._reward = reward

    def action_spec(self, physics):
        return self._task.action_spec(physics)

    def observation_spec(self, physics):
        return self._task.observation_spec(physics)

    def get_observation(self, physics):
        return self._task.get_observation(physics)

    def get_reward(self, physics):
        return self._reward

    def get_termination(self, physics):
        return self._task.get_termination(physics)


def repeated_suite_builder(domain: str, task: str, repeat: int) -> Callable[[int], control.Environment]:
    """Returns ``builder(seed)`` loading a suite task whose actions are repeated ``repeat`` times.

    Example:
        >>> env = repeated_suite_builder("cheetah", "run", 2)(0)
        >>> env.reset().observation["position"].shape
        (8,)
    """
    if repeat < 1:
        raise ValueError(f"action repeat must be at least 1, got {repeat}")

    @seeds_task_only
    def build(seed: int) -> control.Environment:
        base = load_suite(domain, task, seed)
        n_sub_steps = base._n_sub_steps
        time_limit = base._step_limit * base.physics.timestep() * n_sub_steps
        return control.Environment(
            base.physics,
            RepeatedActionTask(base.task, repeat, n_sub_steps),
            time_limit=time_limit / repeat,
            n_sub_steps=n_sub_steps,
        )

    return build
