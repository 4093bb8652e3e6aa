"""A batch of dm-control environments stepped in one process, as one EnvBase.

TorchRL's stock path for N dm-control environments in one process is
``SerialEnv(N, DMControlEnv)`` plus ``InitTracker``, ``StepCounter`` and
``RewardSum``: every step of every environment goes through its own
``TimeStep``, its own TensorDict and a chain of transforms. Here the N
environments share preallocated numpy buffers, the per-environment work is
only what ``control.Environment.step`` does (task hooks and physics), and the
bookkeeping those transforms would add is kept as numpy counters, so that one
batched step builds one TensorDict of a few tensors.
"""

from collections.abc import Callable

import numpy as np
import torch
from dm_control.rl import control
from dm_env import specs as dm_specs
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from torchrl_il.keys import (
    ACTION,
    DONE,
    EPISODE_REWARD,
    IS_INIT,
    OBSERVATION,
    REWARD,
    STEP_COUNT,
    TERMINATED,
    TRUNCATED,
)

_RESET = "_reset"
_STEP = "_step"


class BatchedDMControlEnv(EnvBase):
    """``num_envs`` dm-control environments stepped together in one process.

    Each step of environment ``i`` does exactly what
    ``dm_control.rl.control.Environment.step`` does (``task.before_step``,
    ``physics.step``, ``task.after_step``, ``task.get_reward``,
    ``task.get_observation``, then the step-limit and ``task.get_termination``
    logic), so observations and rewards are bit-for-bit those of stepping
    ``env_fn(seed + i)`` by hand, cast from float64 to float32. What is skipped
    is the wrapping around it: ``TimeStep`` tuples, per-environment tensors and
    per-step transforms.

    Entries, all with batch size ``[num_envs]``:

    * ``"observation"``: float32 ``[num_envs, obs_dim]``, the entries of the
      dm-control observation in ``observation_spec()`` order, each raveled,
      concatenated.
    * ``"action"``: float32, bounded by the dm-control action spec.
    * ``("next", "reward")``: float32 ``[num_envs, 1]``.
    * ``"done"``, ``"terminated"``, ``"truncated"``: bool ``[num_envs, 1]``.
    * ``"is_init"``, ``"step_count"``, ``"episode_reward"``: what TorchRL's
      ``InitTracker``, ``StepCounter`` and ``RewardSum`` would write.

    Only the generic ``control.Environment`` API is used, so any task built
    as a ``control.Environment`` works, not only the suite's.

    Args:
        env_fn: Builds one dm-control environment from an integer task seed.
        num_envs: How many environments to step together.
        seed: Environment ``i`` is built by ``env_fn(seed + i)``.
        device: Device of the returned tensors; stepping is on the CPU.

    Examples:
        >>> from dm_control import suite
        >>> env = BatchedDMControlEnv(
        ...     lambda s: suite.load("cartpole", "swingup", task_kwargs={"random": s}),
        ...     num_envs=4,
        ... )
        >>> rollout = env.rollout(10)
        >>> rollout["next", "observation"].shape
        torch.Size([4, 10, 5])
    """

    def __init__(
        self,
        env_fn: Callable[[int], control.Environment],
        num_envs: int,
        *,
        seed: int = 0,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.env_fn = env_fn
        self.num_envs = num_envs
        self._build_envs(seed)
        self._obs_slices = self._observation_layout(self._envs[0])
        obs_dim = self._obs_slices[-1][1].stop if self._obs_slices else 0
        self._obs = np.zeros((num_envs, obs_dim), dtype=np.float64)
        self._reward = np.zeros(num_envs, dtype=np.float64)
        self._terminated = np.zeros(num_envs, dtype=bool)
        self._truncated = np.zeros(num_envs, dtype=bool)
        self._step_count = np.zeros(num_envs, dtype=np.int64)
        # float32, summed in float32 as RewardSum sums the float32 rewards.
        self._episode_reward = np.zeros(num_envs, dtype=np.float32)
        self._make_specs(obs_dim)
        # Tensors move only when a non-CPU device was asked for.
        self._to_device = self.device is not None and self.device.type != "cpu"

    def _build_envs(self, seed: int) -> None:
        self._envs = [self.env_fn(seed + i) for i in range(self.num_envs)]
        self._tasks = [env.task for env in self._envs]
        self._physics = [env.physics for env in self._envs]
        self._n_sub_steps = [env._n_sub_steps for env in self._envs]
        self._step_limits = [env._step_limit for env in self._envs]

    @staticmethod
    def _observation_layout(env: control.Environment) -> list[tuple[str, slice]]:
        layout = []
        start = 0
        for key, spec in env.observation_spec().items():
            size = int(np.prod(spec.shape, dtype=np.int64))
            layout.append((key, slice(start, start + size)))
            start += size
        return layout

    def _make_specs(self, obs_dim: int) -> None:
        n = self.num_envs
        action_spec = self._envs[0].action_spec()
        if not isinstance(action_spec, dm_specs.BoundedArray):
            raise TypeError(
                f"Only a single bounded action array is supported, got {action_spec!r}."
            )
        action_shape = (n, *action_spec.shape)
        self.action_spec = Bounded(
            low=torch.from_numpy(
                np.broadcast_to(action_spec.minimum, action_spec.shape).astype(
                    np.float32
                )
            ).expand(action_shape),
            high=torch.from_numpy(
                np.broadcast_to(action_spec.maximum, action_spec.shape).astype(
                    np.float32
                )
            ).expand(action_shape),
            shape=action_shape,
            dtype=torch.float32,
            device=self.device,
        )
        self.observation_spec = Composite(
            {
                OBSERVATION: Unbounded(
                    shape=(n, obs_dim), dtype=torch.float32, device=self.device
                ),
                IS_INIT: Categorical(
                    2, shape=(n, 1), dtype=torch.bool, device=self.device
                ),
                STEP_COUNT: Bounded(
                    low=0,
                    high=torch.iinfo(torch.int64).max,
                    shape=(n, 1),
                    dtype=torch.int64,
                    device=self.device,
                ),
                EPISODE_REWARD: Unbounded(
                    shape=(n, 1), dtype=torch.float32, device=self.device
                ),
            },
            shape=(n,),
            device=self.device,
        )
        self.reward_spec = Unbounded(
            shape=(n, 1), dtype=torch.float32, device=self.device
        )
        done = Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            {DONE: done.clone(), TERMINATED: done.clone(), TRUNCATED: done.clone()},
            shape=(n,),
            device=self.device,
        )

    def _write_observation(self, i: int, observation) -> None:
        row = self._obs[i]
        for key, where in self._obs_slices:
            row[where] = np.ravel(observation[key])

    def _reset_env(self, i: int) -> None:
        # What control.Environment.reset does, minus the TimeStep.
        task, physics = self._tasks[i], self._physics[i]
        with physics.reset_context():
            task.initialize_episode(physics)
        self._write_observation(i, task.get_observation(physics))
        self._step_count[i] = 0
        self._episode_reward[i] = 0.0
        self._terminated[i] = False
        self._truncated[i] = False

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get(_RESET, None)
        if reset is None:
            indices = range(self.num_envs)
            is_init = torch.ones(self.num_envs, 1, dtype=torch.bool)
        else:
            reset = reset.reshape(self.num_envs).cpu()
            indices = np.flatnonzero(reset.numpy())
            is_init = reset.unsqueeze(-1).clone()
        for i in indices:
            self._reset_env(i)
        not_done = torch.zeros(self.num_envs, 1, dtype=torch.bool)
        return self._tensordict(
            {
                OBSERVATION: self._observation_tensor(),
                DONE: not_done,
                TERMINATED: not_done.clone(),
                TRUNCATED: not_done.clone(),
                IS_INIT: is_init,
                STEP_COUNT: torch.from_numpy(self._step_count.copy()).unsqueeze(-1),
                EPISODE_REWARD: torch.from_numpy(
                    self._episode_reward.copy()
                ).unsqueeze(-1),
            }
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.get(_STEP, None) is not None:
            raise NotImplementedError(
                "Partial steps ('_step') are not supported: all environments step."
            )
        # One cast for the batch; set_control would cast each row to float64
        # anyway, so this changes no value.
        actions = tensordict.get(ACTION).detach().cpu().numpy().astype(np.float64)
        obs, obs_slices = self._obs, self._obs_slices
        reward, terminated, truncated = (
            self._reward,
            self._terminated,
            self._truncated,
        )
        step_count = self._step_count
        for i, (task, physics, n_sub_steps, step_limit) in enumerate(
            zip(self._tasks, self._physics, self._n_sub_steps, self._step_limits)
        ):
            # The body of control.Environment.step, in its order; physics.step
            # keeps its check_invalid_state, so a diverging simulation raises
            # PhysicsError as it would there.
            task.before_step(actions[i], physics)
            physics.step(n_sub_steps)
            task.after_step(physics)
            reward[i] = task.get_reward(physics)
            observation = task.get_observation(physics)
            row = obs[i]
            for key, where in obs_slices:
                row[where] = np.ravel(observation[key])
            count = step_count[i] + 1
            step_count[i] = count
            if count >= step_limit:
                discount = 1.0
            else:
                discount = task.get_termination(physics)
            # As TorchRL's DMControlEnv: a last step whose discount is close
            # to 1 (the time limit, by default) is a truncation, any other
            # last step a termination.
            if discount is None:
                terminated[i] = truncated[i] = False
            elif np.isclose(discount, 1):
                terminated[i], truncated[i] = False, True
            else:
                terminated[i], truncated[i] = True, False
        reward32 = reward.astype(np.float32)
        self._episode_reward += reward32
        terminated_t = torch.from_numpy(terminated.copy()).unsqueeze(-1)
        truncated_t = torch.from_numpy(truncated.copy()).unsqueeze(-1)
        return self._tensordict(
            {
                OBSERVATION: self._observation_tensor(),
                REWARD: torch.from_numpy(reward32).unsqueeze(-1),
                DONE: terminated_t | truncated_t,
                TERMINATED: terminated_t,
                TRUNCATED: truncated_t,
                IS_INIT: torch.zeros(self.num_envs, 1, dtype=torch.bool),
                STEP_COUNT: torch.from_numpy(step_count.copy()).unsqueeze(-1),
                EPISODE_REWARD: torch.from_numpy(
                    self._episode_reward.copy()
                ).unsqueeze(-1),
            }
        )

    def _observation_tensor(self) -> torch.Tensor:
        # A fresh tensor each step: the buffer is overwritten by the next one.
        return torch.from_numpy(self._obs.astype(np.float32))

    def _tensordict(self, entries: dict[str, torch.Tensor]) -> TensorDictBase:
        if self._to_device:
            entries = {key: value.to(self.device) for key, value in entries.items()}
        return TensorDict(entries, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        # Rebuilding from env_fn makes a seeded environment exactly the one a
        # user would get from env_fn(seed + i), whatever the task draws from
        # its seed and when.
        if seed is not None:
            self._build_envs(seed)
