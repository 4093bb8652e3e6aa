"""Corrective augmentation: expert labels on perturbed states near the demonstrations.

Behavioural cloning only sees the states the expert visits, so a learner that drifts
off them meets states it never saw a label for. Self-driving and drone systems got
labels for such states from side cameras: images shifted and rotated away from the
expert's path, labelled with the steering that brings the vehicle back (Bojarski et
al., 2016, "End to End Learning for Self-Driving Cars"; Giusti et al., 2016, "A
Machine Learning Approach to Visual Perception of Forest Trails for Mobile Robots").
In a simulator the same is done exactly: the physics state of a demonstration step is
restored, perturbed, and the expert labels the observation of the perturbed state.
The learner never runs.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_il import keys
from torchrl_il.data.sources import CORRECTIVE, DEMONSTRATION, set_source
from torchrl_il.envs import BatchedDMControlEnv, get_task, make_env

__all__ = ["collect_corrective"]


def collect_corrective(
    task: str,
    expert: TensorDictModuleBase,
    num_episodes: int,
    *,
    seed: int,
    episode_steps: int = 1000,
    num_labels: int,
    position_scale: float = 0.1,
    velocity_scale: float = 0.1,
    generator_seed: int = 0,
    num_envs: int = 16,
) -> tuple[TensorDictBase, TensorDictBase]:
    """Collects expert episodes and expert labels on perturbed states near them.

    The expert drives ``num_episodes`` episodes, as in
    :func:`~torchrl_il.collectors.collect_demonstrations` (environment ``i`` has task seed
    ``seed + i``, episode ``k`` is episode ``k // num_envs`` of environment
    ``k % num_envs``), and the physics state (``qpos``, ``qvel``, ``act``) of every
    step is recorded. Then ``num_labels`` demonstration steps are drawn uniformly,
    with replacement; each one's state is restored and perturbed,

    * ``qpos <- qpos (+) position_scale * N(0, 1)``, one draw per degree of freedom,
      added in the joint's own units (radians for a hinge, metres for a slide;
      ``mj_integratePos`` adds it as a rotation vector for a ball or free joint, so
      quaternions stay unit), and
    * ``qvel <- qvel + velocity_scale * N(0, 1)`` (radians or metres per second),

    and the expert labels the observation of the perturbed state (the method of
    Bojarski et al., 2016, and Giusti et al., 2016, in simulation). The activations
    ``act`` and the task's model (the reacher's target, for example) stay those of
    the demonstration episode.

    Only a Markov expert can label an isolated state: a stateful one would need the
    history that led there.

    Note:
        The observation is ``task.get_observation`` of the perturbed physics, so it
        must be a function of the physics, as it is for the suite's tasks. With zero
        noise it equals the demonstration's observation exactly for tasks whose
        observations are positions, velocities and what kinematics derives from them
        (cartpole, reacher); readings of acceleration-stage sensors (touch, force,
        accelerometer) are recomputed by ``mj_forward`` with zero controls, where the
        demonstration reported those of the previous step. Joint limits are not
        enforced on the perturbed positions.

    Args:
        task: a registered task name.
        expert: a TensorDict module that reads ``"observation"`` and writes
            ``"expert_action"``; it also drives the demonstrations.
        num_episodes: how many demonstration episodes.
        seed: the first environment's task seed (environment i gets ``seed + i``).
        episode_steps: episodes are cut after this many steps (as a time limit:
            the last step is ``"truncated"``); at most the task's own limit matters.
        num_labels: how many perturbed states to label.
        position_scale: standard deviation of the position noise, in joint units.
        velocity_scale: standard deviation of the velocity noise, in joint units per second.
        generator_seed: seeds the draws of steps and noise.
        num_envs: environments stepped together.

    Returns:
        ``(demos, corrective)``. ``demos`` is a flat TensorDict of transitions with the
        entries of :func:`~torchrl_il.collectors.collect_episodes` (``"observation"``,
        ``"action"``, ``"expert_action"``, ``"episode"``, ``("next", ...)``) and
        ``"source"`` = :data:`~torchrl_il.data.sources.DEMONSTRATION`. ``corrective``
        is a flat TensorDict of ``num_labels`` entries: ``"observation"`` (float32,
        laid out as the environment's), ``"expert_action"``, ``"source"`` =
        :data:`~torchrl_il.data.sources.CORRECTIVE`, and the ``"episode"`` and
        ``"step_count"`` of the demonstration step that was perturbed.

    Raises:
        ValueError: the expert is stateful, or an argument is out of range.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> spec = make_env("cartpole_swingup").action_spec
        >>> expert = make_expert("cartpole_swingup", action_spec=spec)
        >>> demos, corrective = collect_corrective(
        ...     "cartpole_swingup", expert, 2, seed=0, episode_steps=100, num_labels=50)
        >>> demos.shape, corrective.shape
        (torch.Size([200]), torch.Size([50]))
    """
    if getattr(expert, "is_stateful", False):
        raise ValueError(
            "collect_corrective needs a Markov (stateless) expert: a stateful expert "
            "cannot label an isolated perturbed state without the history that led to it"
        )
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be at least 1, got {num_episodes}")
    if episode_steps < 1:
        raise ValueError(f"episode_steps must be at least 1, got {episode_steps}")
    if num_labels < 0:
        raise ValueError(f"num_labels must be non-negative, got {num_labels}")
    if position_scale < 0 or velocity_scale < 0:
        raise ValueError(
            f"noise scales must be non-negative, got position_scale={position_scale}, "
            f"velocity_scale={velocity_scale}"
        )
    if not get_task(task).has_physics:
        raise ValueError(f"corrective labels perturb dm-control physics states, which task {task!r} (a TorchRL "
                         "task) has none of")
    env = make_env(task, seed=seed, num_envs=min(num_envs, num_episodes))
    with torch.no_grad():
        demos, states, snapshots = _collect_with_states(env, expert, num_episodes, episode_steps)
        observation, episode, step = _perturbed_observations(
            env, demos, states, snapshots, num_labels, position_scale, velocity_scale,
            generator_seed,
        )
        corrective = TensorDict({keys.OBSERVATION: observation}, batch_size=[num_labels])
        expert(corrective)
    env.close()
    set_source(corrective, CORRECTIVE)
    corrective.set(keys.EPISODE, episode)
    corrective.set(keys.STEP_COUNT, step.unsqueeze(-1))
    return set_source(demos, DEMONSTRATION), corrective


def _collect_with_states(
    env: BatchedDMControlEnv, expert: TensorDictModuleBase, num_episodes: int, episode_steps: int
) -> tuple[TensorDictBase, list[np.ndarray], list]:
    """Steps the expert through the env, recording each step's physics state.

    Returns the transitions (ordered by episode, then time), the physics states of each
    episode's steps, and a copy of each episode's physics taken right after its reset.
    """
    n = env.num_envs
    physics_of = [dm_env.physics for dm_env in env._envs]
    # Environment i runs episodes i, i + n, ..., the order collect_episodes uses.
    episode_now = torch.arange(n)
    steps_now = torch.zeros(n, dtype=torch.long)
    states: list[list[np.ndarray]] = [[] for _ in range(num_episodes)]
    # The task may set parts of the model at reset (the reacher's target position),
    # and an environment goes on to its next episode, so each episode's model is
    # kept as it was during that episode.
    snapshots: list = [None] * num_episodes

    def begin(i: int) -> None:
        if episode_now[i] < num_episodes:
            snapshots[episode_now[i]] = physics_of[i].copy(share_model=False)

    td = env.reset()
    for i in range(n):
        begin(i)
    transitions, episode_ids = [], []
    while (episode_now < num_episodes).any():
        active = episode_now < num_episodes
        for i in torch.nonzero(active).flatten().tolist():
            states[episode_now[i]].append(physics_of[i].get_state())
        expert(td)
        td.set(keys.ACTION, td.get(keys.EXPERT_ACTION))
        td = env.step(td)
        steps_now += 1
        # An episode cut short ends as a time limit does: truncated.
        cut = (steps_now >= episode_steps).unsqueeze(-1)
        next_td = td.get(keys.NEXT)
        next_td.set(keys.TRUNCATED, next_td.get(keys.TRUNCATED) | cut)
        next_td.set(keys.DONE, next_td.get(keys.DONE) | cut)
        ended = next_td.get(keys.DONE).squeeze(-1)
        # Cloned before the reset below, which may write into tensors shared with it.
        transitions.append(td.clone())
        episode_ids.append(torch.where(active, episode_now, -1))
        td = env.maybe_reset(env.step_mdp(td))
        for i in torch.nonzero(ended).flatten().tolist():
            episode_now[i] += n
            steps_now[i] = 0
            begin(i)
    data = torch.stack(transitions, 1).reshape(-1)  # env-major: each env's steps in time order
    episode = torch.stack(episode_ids, 1).reshape(-1)
    mask = episode >= 0
    data = data[mask]
    data.set(keys.EPISODE, episode[mask])
    data = data[torch.argsort(data.get(keys.EPISODE), stable=True)]
    return data, [np.stack(s) for s in states], snapshots


def _perturbed_observations(
    env: BatchedDMControlEnv,
    demos: TensorDictBase,
    states: list[np.ndarray],
    snapshots: list,
    num_labels: int,
    position_scale: float,
    velocity_scale: float,
    generator_seed: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Draws demonstration steps, perturbs their states, and returns the observations.

    Returns the float32 observations, and the episode and step of each drawn state.
    """
    generator = torch.Generator().manual_seed(generator_seed)
    episode_of = demos.get(keys.EPISODE)
    lengths = torch.tensor([len(s) for s in states])
    starts = torch.cumsum(lengths, 0) - lengths
    # Everything is drawn up front, in one order, so the draws depend only on the
    # seed and the demonstrations, never on the scales: a larger scale moves the same
    # states further along the same directions.
    index = torch.randint(demos.shape[0], (num_labels,), generator=generator)
    nv = snapshots[0].model.nv
    position_noise = torch.randn(num_labels, nv, generator=generator, dtype=torch.float64)
    velocity_noise = torch.randn(num_labels, nv, generator=generator, dtype=torch.float64)
    episode = episode_of[index]
    step = index - starts[episode]
    task_of = [dm_env.task for dm_env in env._envs]
    layout = env._obs_layout
    obs_dim = layout[-1][1].stop if layout else 0
    observation = np.zeros((num_labels, obs_dim), dtype=np.float64)
    position_noise = (position_scale * position_noise).numpy()
    velocity_noise = (velocity_scale * velocity_noise).numpy()
    n = env.num_envs
    for k, (e, t) in enumerate(zip(episode.tolist(), step.tolist())):
        # The copy taken at the episode's start has the episode's model; each label
        # sets the whole state, so labels do not depend on one another's order.
        physics = snapshots[e]
        physics.set_state(states[e][t])
        qpos = physics.data.qpos
        mujoco.mj_integratePos(physics.model.ptr, qpos, position_noise[k], 1.0)
        physics.data.qvel[:] += velocity_noise[k]
        # A restored state only has qpos/qvel/act: mj_forward recomputes what the
        # observation reads from them (body poses, sensor readings).
        physics.forward()
        values = task_of[e % n].get_observation(physics)
        for key, columns, ravel in layout:
            value = values[key]
            observation[k, columns] = value.ravel() if ravel else value
    return (
        torch.from_numpy(observation.astype(np.float32)),
        episode,
        step,
    )
