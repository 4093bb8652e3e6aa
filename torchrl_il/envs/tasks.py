"""The built-in tasks: eight dm-control suite tasks, two custom tasks and a gymnasium task.

Their scripted experts are paired with them in :mod:`torchrl_il.experts.registry`. The
locomotion tasks (``cheetah_run``, ``walker_walk``) have no scripted controller: their
experts are SAC actors trained by ``scripts/train_expert.py`` and shipped in the
package, each task's own expert (``expert_kind="learned"``). They repeat each action
(cheetah 4, walker 2 control steps) for every algorithm. ``gym_pendulum`` is gymnasium's
``Pendulum-v1`` (200 steps of 0.05 s), a TorchRL task (:mod:`torchrl_il.envs.torchrl_tasks`).
"""

from __future__ import annotations

import torch

from torchrl_il.envs.action_repeat import repeated_suite_builder
from torchrl_il.envs.point_mass_cue import build_point_mass_cue, cue_outcome, cue_success
from torchrl_il.envs.point_mass_obstacle import build_point_mass_obstacle, obstacle_outcome, obstacle_success
from torchrl_il.envs.registry import TaskSpec, register_task, suite_builder
from torchrl_il.envs.torchrl_tasks import gym_task

# Success for reaching tasks: the agent is in the target (reward near its maximum)
# on average over the last 100 steps of the episode.
_SUCCESS_WINDOW = 100
_SUCCESS_LEVEL = 0.8
# Control steps per agent step on the locomotion tasks, as is usual for them: cheetah 4
# (250 agent steps per episode), walker 2 (500).
CHEETAH_ACTION_REPEAT = 4
WALKER_ACTION_REPEAT = 2
# Reacher's interactive rounds cut episodes to 50 steps: a reach takes about 30, and a
# 250-step episode spends most of its labels holding still at a reached target.
REACH_STEPS = 50
# Pendulum-v1's episodes: 200 steps (gymnasium's TimeLimit) of 0.05 s, all of which interactive rounds keep.
GYM_PENDULUM_STEPS = 200


def settled_in_target(rewards: torch.Tensor) -> torch.Tensor:
    """``True`` where the mean reward of the last 100 steps is at least 0.8."""
    return rewards[..., -_SUCCESS_WINDOW:].mean(-1) >= _SUCCESS_LEVEL


BUILTIN_TASKS = (
    TaskSpec("cartpole_balance", suite_builder("cartpole", "balance"),
             domain="cartpole", task="balance"),
    TaskSpec("cartpole_swingup", suite_builder("cartpole", "swingup"),
             domain="cartpole", task="swingup"),
    TaskSpec("pendulum_swingup", suite_builder("pendulum", "swingup"),
             domain="pendulum", task="swingup"),
    TaskSpec("point_mass_easy", suite_builder("point_mass", "easy"),
             success=settled_in_target, domain="point_mass", task="easy"),
    # position: the shoulder (unlimited) and wrist hinge angles.
    TaskSpec("reacher_easy", suite_builder("reacher", "easy"),
             success=settled_in_target, domain="reacher", task="easy", angle_dims=(0, 1),
             collect_episode_steps=REACH_STEPS),
    TaskSpec("reacher_hard", suite_builder("reacher", "hard"),
             success=settled_in_target, domain="reacher", task="hard", angle_dims=(0, 1),
             collect_episode_steps=REACH_STEPS),
    TaskSpec("point_mass_obstacle", build_point_mass_obstacle,
             success=obstacle_success, success_from="observations", outcomes=obstacle_outcome),
    TaskSpec("point_mass_cue", build_point_mass_cue,
             success=cue_success, outcomes=cue_outcome),
    TaskSpec("cheetah_run", repeated_suite_builder("cheetah", "run", CHEETAH_ACTION_REPEAT),
             action_repeat=CHEETAH_ACTION_REPEAT, expert_kind="learned"),
    TaskSpec("walker_walk", repeated_suite_builder("walker", "walk", WALKER_ACTION_REPEAT),
             action_repeat=WALKER_ACTION_REPEAT, expert_kind="learned", collect_episode_steps=500),
    gym_task("gym_pendulum", "Pendulum-v1", collect_episode_steps=GYM_PENDULUM_STEPS, control_rate=20.0),
)

for _spec in BUILTIN_TASKS:
    register_task(_spec)
