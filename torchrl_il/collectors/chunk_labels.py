"""Chunk labels from the expert's own rollout: what the expert would do from each visited state.

A learner that predicts action chunks (:class:`~torchrl_il.policies.ActionChunkPolicy`)
is trained on chunks of ``k`` labels. On a trajectory the expert drove, the next ``k``
labels of the episode are the expert's own chunk; on a trajectory the learner drove,
they are the expert's labels at the states the *learner* visited next, not what the
expert would have done from the state. :class:`ChunkLabeller` labels a visited state
with the expert's own chunk instead: the physics state (``get_state`` of MuJoCo's full
physics: time, positions, velocities, activations and what else the dynamics read)
and the expert's own state (its entries under ``("expert_state", ...)``, a delayed
expert's queue of past actions or a smoothed expert's previous output) are copied to a
copy of the environment, and the expert is rolled forward ``k - 1`` more steps there.
The running collection is not touched: its physics is only read, and the rollouts run
a copy of the expert (a noisy expert's generator in the collection draws what it would
draw without them; the copy's restarts for each batch of a round, see :meth:`ChunkLabeller.reseed`).
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import torch
from dm_control.rl import control
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, TransformedEnv

from torchrl_il import keys
from torchrl_il.envs import BatchedDMControlEnv
from torchrl_il.experts.base import EXPERT_STATE
from torchrl_il.policies.chunking import ActionChunkPolicy
from torchrl_il.policies.seeding import reseed

__all__ = ["PHYSICS_STATE", "ChunkLabeller", "chunk_length"]

#: What a chunk rollout restores of the physics: everything MuJoCo integrates from
#: (the simulation time included, which a task may read, as ``point_mass_cue`` does).
PHYSICS_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def chunk_length(policy: TensorDictModuleBase) -> int:
    """The actions a policy predicts at once: its :class:`~torchrl_il.policies.ActionChunkPolicy`'s ``chunk``, else 1.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.policies import make_policy
        >>> spec = Bounded(-1, 1, shape=(1,))
        >>> chunk_length(make_policy("deterministic", Unbounded(shape=(3,)), spec, chunk=4, num_cells=(8,)))
        4
        >>> chunk_length(make_policy("deterministic", Unbounded(shape=(3,)), spec, num_cells=(8,)))
        1
    """
    for module in policy.modules():
        if isinstance(module, ActionChunkPolicy):
            return module.chunk
    return 1


def _base_env(env: EnvBase) -> BatchedDMControlEnv:
    while isinstance(env, TransformedEnv):
        env = env.base_env
    if not isinstance(env, BatchedDMControlEnv):
        raise TypeError(f"chunk labels restore dm-control physics states: they need a BatchedDMControlEnv "
                        f"(a dm-control task) to copy the physics of, got {type(env).__name__}")
    return env


class _EnvCopy:
    """A copy of one dm-control environment (its task and its physics, model included) to roll out on."""

    def __init__(self, env: control.Environment) -> None:
        self.task = copy.deepcopy(env.task)
        self.physics = env.physics.copy(share_model=False)
        self.physics.legacy_step = env.physics.legacy_step
        self.n_sub_steps = env._n_sub_steps  # noqa: SLF001

    def restore(self, state: np.ndarray) -> None:
        """Sets the physics state and recomputes what is derived from it (``mj_forward``)."""
        self.physics.set_state(state, PHYSICS_STATE)
        self.physics.forward()

    def observe(self, layout: list) -> np.ndarray:
        """The task's observation, flat and laid out as the batched environment's (``layout``)."""
        row = np.zeros(layout[-1][1].stop if layout else 0)
        values = self.task.get_observation(self.physics)
        for key, columns, ravel in layout:
            value = values[key]
            row[columns] = value.ravel() if ravel else value
        return row

    def step(self, action: np.ndarray) -> bool:
        """One control step, as ``control.Environment.step`` takes it; whether the task ended the episode."""
        self.task.before_step(action, self.physics)
        self.physics.step(self.n_sub_steps)
        self.task.after_step(self.physics)
        return self.task.get_termination(self.physics) is not None


class ChunkLabeller:
    """Labels each visited state with the expert's own chunk of ``chunk`` actions from it.

    Step 0 of a state's chunk is the expert's label of the state itself (the
    ``"expert_action"`` the collection computed); step ``j >= 1`` is the expert's action
    after ``j`` steps of its own from the state, on a copy of the environment restored
    to the state's physics, the expert starting from the state it carried out of the
    visited step. Where the rollout would cross the episode's end (the task terminates,
    or the step count reaches the time limit, ``max_episode_steps`` included), the
    remaining steps repeat the last label and are marked in ``"chunk_is_pad"``, as
    :func:`~torchrl_il.objectives.chunking.chunk_targets` pads at an episode's end.
    The labels are written as ``"expert_action_chunk"`` ``[*B, k, d]`` and
    ``"chunk_is_pad"`` ``[*B, k]``, the entries the chunk loss trains on
    (:class:`~torchrl_il.objectives.ActionChunkLoss` keeps stored ones).

    Each episode's copy of an environment is taken at its first step, so it has the
    episode's task and model (the reacher's target, the cue's goal), which the physics
    state does not hold; the task is assumed to change nothing but the physics during
    an episode, as the suite's tasks do. The expert actions computed for a state are its
    unpadded steps: :meth:`expert_actions` counts them.

    Args:
        expert: the expert (writes ``"expert_action"``, keeps its state under
            ``("expert_state", ...)``); the rollouts run a copy of it.
        chunk: ``k``, the labels per visited state (at least 2).

    Example:
        >>> from torchrl_il.collectors import MixturePolicy, add_primers
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> from torchrl_il.policies import make_policy
        >>> env = make_env("cartpole_swingup", num_envs=2, max_episode_steps=10)
        >>> expert = make_expert("cartpole_swingup", action_spec=env.action_spec)
        >>> learner = make_policy("deterministic", env.observation_spec["observation"], env.action_spec, chunk=4)
        >>> labeller = ChunkLabeller(expert, 4)
        >>> policy = labeller.labelling(MixturePolicy(expert, learner, action_spec=env.action_spec), env)
        >>> td = add_primers(env, policy).rollout(10, policy)
        >>> td["expert_action_chunk"].shape, td["chunk_is_pad"][0, -1].tolist()
        (torch.Size([2, 10, 4, 1]), [False, True, True, True])
    """

    def __init__(self, expert: TensorDictModuleBase, chunk: int) -> None:
        if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 2:
            raise ValueError(f"a ChunkLabeller needs chunk of at least 2, got {chunk}")
        self.expert = copy.deepcopy(expert)
        self.chunk = chunk
        self.action_key = getattr(expert, "action_key", keys.EXPERT_ACTION)

    def reseed(self, seed: int) -> None:
        """Restarts the generators the rollouts' expert draws from (a noisy expert's noise) from ``seed``."""
        for module in self.expert.modules():
            generator = getattr(module, "generator", None)
            if isinstance(generator, torch.Generator):
                generator.manual_seed(seed)
        reseed(self.expert, seed)

    @staticmethod
    def expert_actions(data: TensorDictBase) -> int:
        """The expert actions computed for ``data``'s chunk labels: their unpadded steps."""
        return int((~data.get(keys.CHUNK_IS_PAD)).sum())

    def labelling(self, policy: TensorDictModuleBase, env: EnvBase) -> TensorDictModuleBase:
        """``policy`` (which writes the expert's label), then this labeller's chunk of each state of ``env``."""
        return _Labelling(policy, self, _base_env(env))

    @torch.no_grad()
    def label(self, tensordict: TensorDictBase, env: BatchedDMControlEnv, copies: list) -> TensorDictBase:
        """Writes the chunk labels of the current states of ``env``'s environments into ``tensordict``.

        ``tensordict`` is the step's, after the expert labelled it: it holds
        ``"expert_action"``, ``"step_count"``, ``"is_init"`` and the expert's next state
        under ``("next", "expert_state")``. ``copies`` holds this collection's copy of
        each environment (``None`` before its first step), renewed where an episode starts.
        """
        n, k = env.num_envs, self.chunk
        first = tensordict.get(self.action_key)
        is_init = tensordict.get(keys.IS_INIT).reshape(n).tolist()
        for i, (live, start) in enumerate(zip(env._envs, is_init)):  # noqa: SLF001
            if start or copies[i] is None:
                copies[i] = _EnvCopy(live)
            copies[i].restore(live.physics.get_state(PHYSICS_STATE))
        steps = tensordict.get(keys.STEP_COUNT).reshape(n).tolist()
        limits = env._step_limits.tolist()  # noqa: SLF001
        alive = [True] * n
        labels = [first]
        pad = torch.zeros(n, k, dtype=torch.bool)
        state = tensordict.get((keys.NEXT, EXPERT_STATE), None)
        action = first
        for j in range(1, k):
            executed = action.detach().cpu().numpy().astype(np.float64)
            for i in range(n):
                if alive[i]:
                    ended = copies[i].step(executed[i])
                    alive[i] = not ended and steps[i] + j < limits[i]
            layout = env._obs_layout  # noqa: SLF001
            observation = torch.from_numpy(np.stack([c.observe(layout) for c in copies]).astype(np.float32))
            rollout = TensorDict({keys.OBSERVATION: observation,
                                  keys.IS_INIT: torch.zeros(n, 1, dtype=torch.bool)}, [n])
            if state is not None:
                rollout.set(EXPERT_STATE, state)
            self.expert(rollout)
            now = torch.tensor(alive).unsqueeze(-1)
            action = torch.where(now, rollout.get(self.action_key), action)
            state = rollout.get((keys.NEXT, EXPERT_STATE), None)
            labels.append(action)
            pad[:, j] = ~now.squeeze(-1)
            if not any(alive):
                labels.extend([action] * (k - 1 - j))
                pad[:, j + 1:] = True
                break
        tensordict.set(keys.EXPERT_ACTION_CHUNK, torch.stack(labels, -2))
        tensordict.set(keys.CHUNK_IS_PAD, pad)
        return tensordict


class _Labelling(TensorDictModuleBase):
    """Runs a policy, then writes its :class:`ChunkLabeller`'s chunk labels of the step's states."""

    def __init__(self, policy: TensorDictModuleBase, labeller: ChunkLabeller, env: BatchedDMControlEnv) -> None:
        super().__init__()
        self.policy = policy
        self.labeller = labeller
        self.env = env
        self._copies: list = [None] * env.num_envs
        self.in_keys = list(dict.fromkeys([*policy.in_keys, keys.STEP_COUNT, keys.IS_INIT]))
        self.out_keys = list(dict.fromkeys([*policy.out_keys, keys.EXPERT_ACTION_CHUNK, keys.CHUNK_IS_PAD]))

    def make_primer(self):
        make = getattr(self.policy, "make_primer", None)
        return make() if make is not None else None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.policy(tensordict)
        return self.labeller.label(tensordict, self.env, self._copies)
