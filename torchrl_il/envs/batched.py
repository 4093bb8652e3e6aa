"""A batch of dm-control environments stepped in one process, as one EnvBase.

TorchRL's stock path for N dm-control environments in one process is
``SerialEnv(N, DMControlEnv)`` plus ``InitTracker``, ``StepCounter`` and
``RewardSum``: every step of every environment goes through its own
``TimeStep``, its own TensorDict and a chain of transforms. Here the N
environments share preallocated numpy buffers, the per-environment work is
only what ``control.Environment.step`` does (task hooks and physics), and the
bookkeeping of those transforms is kept as numpy counters, so that one batched
step builds one TensorDict of a few tensors.
"""

import copy
from collections.abc import Callable

import logging

import mujoco
import numpy as np
import torch
from dm_control.mujoco import engine
from dm_control.rl import control
from dm_env import specs as dm_specs
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_il.envs.batch_forms import batch_form
from torchrl_il.envs.registry import SEEDS_TASK_ONLY
from torchrl_il.keys import (
    ACTION,
    DONE,
    EPISODE_REWARD,
    IS_INIT,
    NEXT,
    OBSERVATION,
    REWARD,
    STEP_COUNT,
    TERMINATED,
    TRUNCATED,
)

# TorchRL's own control entries: a partial reset mask and a partial step mask.
_RESET = "_reset"
_STEP = "_step"

def _random_states(task) -> list[np.random.RandomState]:
    # The task's random states, and those of the tasks it wraps (a wrapper keeps the
    # wrapped task as an attribute, as RepeatedActionTask does).
    found, seen, todo = [], set(), [task]
    while todo:
        obj = todo.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        for value in vars(obj).values():
            if isinstance(value, np.random.RandomState):
                if id(value) not in seen:
                    seen.add(id(value))
                    found.append(value)
            elif isinstance(value, control.Task):
                todo.append(value)
    return found


def _reseed_task(task, seed: int) -> None:
    # RandomState.seed(s) leaves a state equal to RandomState(s), the cached Gaussian
    # included, and keeps the objects a wrapper and its task may share.
    for state in _random_states(task):
        state.seed(seed)


def _copy_environment(env: control.Environment, seed: int) -> control.Environment:
    """A copy of a freshly built, never reset ``env`` whose task is seeded ``seed``."""
    clone = copy.copy(env)
    physics = env.physics.copy(share_model=False)
    physics.legacy_step = env.physics.legacy_step
    clone._physics = physics
    clone._task = copy.deepcopy(env.task)
    _reseed_task(clone._task, seed)
    return clone


log = logging.getLogger(__name__)


def _physics_step(physics: engine.Physics, nstep: int) -> Callable[[], None] | None:
    """``physics.step(nstep)`` as direct MuJoCo calls, or ``None`` where it is overridden.

    The body of ``dm_control.mujoco.Physics.step`` without its per-call check of
    MuJoCo's warning counters, which :class:`BatchedDMControlEnv` makes once per
    batch (:func:`_check_physics`); the same calls on the same state.
    """
    if type(physics).step is not engine.Physics.step:
        return None
    model, data = physics.model.ptr, physics.data.ptr
    if not physics.legacy_step:
        return lambda: mujoco.mj_step(model, data, nstep)
    if physics.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4.value:
        def step() -> None:
            mujoco.mj_step(model, data, nstep)
            mujoco.mj_step1(model, data)
    else:
        def step() -> None:
            mujoco.mj_step2(model, data)
            if nstep > 1:
                mujoco.mj_step(model, data, nstep - 1)
            mujoco.mj_step1(model, data)
    return step


def _check_physics(physics: list[engine.Physics], before: np.ndarray) -> None:
    """What ``Physics.check_invalid_state`` does after a step, for a batch: ``PhysicsError`` on a new warning."""
    after = np.stack([p.data.warning.number for p in physics])
    new = after > before
    if not new.any():
        return
    i = int(np.flatnonzero(new.any(-1))[0])
    names = ", ".join(np.compress(new[i], list(mujoco.mjtWarning.__members__)))
    message = engine._INVALID_PHYSICS_STATE.format(warning_names=names)  # noqa: SLF001
    if physics[i]._warnings_cause_exception:  # noqa: SLF001
        raise control.PhysicsError(message)
    log.warning(message)


class BatchedDMControlEnv(EnvBase):
    """``num_envs`` dm-control environments stepped together in one process.

    Each step of environment ``i`` does what
    ``dm_control.rl.control.Environment.step`` does (``task.before_step``,
    ``physics.step``, ``task.after_step``, ``task.get_reward``,
    ``task.get_observation``, then the step limit or
    ``task.get_termination``), and each reset what
    ``control.Environment.reset`` does, so observations and rewards are
    bit-for-bit those of stepping ``env_fn(seed + i)`` by hand, cast from
    float64 to float32. What is skipped is the wrapping around them:
    ``TimeStep`` tuples, per-environment tensors and per-step transforms.

    Entries, all with batch size ``[num_envs]``:

    * ``"observation"``: float32 ``[num_envs, obs_dim]``, the entries of the
      dm-control observation in ``observation_spec()`` order, each raveled,
      concatenated.
    * ``"action"``: float32, bounded by the dm-control action spec.
    * ``("next", "reward")``: float32 ``[num_envs, 1]``.
    * ``"done"``, ``"terminated"``, ``"truncated"``: bool ``[num_envs, 1]``,
      set as TorchRL's ``DMControlEnv`` sets them.
    * ``"is_init"``, ``"step_count"``, ``"episode_reward"``: what TorchRL's
      ``InitTracker``, ``StepCounter`` and ``RewardSum`` would write.

    Only the generic ``control.Environment`` API is used, so any task built
    as a ``control.Environment`` works, not only the suite's. As with any
    TorchRL env, an environment that is done must be reset (``"_reset"``)
    before it steps again; ``Collector`` and ``rollout`` do this.

    Args:
        env_fn: Builds one dm-control environment from an integer task seed.
        num_envs: How many environments to step together.
        seed: Environment ``i`` is built by ``env_fn(seed + i)``.
        max_episode_steps: Cut episodes short after this many steps (a
            truncation, as the task's own time limit is); ``None`` keeps the
            task's limit.
        device: Device of the returned tensors; stepping is on the CPU.
        fast_paths: compute rewards and observations with the task's batch
            form where it has one (:mod:`torchrl_il.envs.batch_forms`), and step
            the physics by direct MuJoCo calls with one check of its warnings per
            batch; the same values as stepping environment by environment with
            dm-control's own methods, which ``False`` does.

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
        max_episode_steps: int | None = None,
        device: torch.device | str | None = None,
        fast_paths: bool = True,
    ) -> None:
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be at least 1, got {max_episode_steps}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.max_episode_steps = max_episode_steps
        self.env_fn = env_fn
        self.num_envs = num_envs
        self.fast_paths = fast_paths
        self._envs = self._build(seed)
        self._obs_layout = self._observation_layout(self._envs[0])
        obs_dim = self._obs_layout[-1][1].stop if self._obs_layout else 0
        self._obs = np.zeros((num_envs, obs_dim), dtype=np.float64)
        self._reward = np.zeros(num_envs, dtype=np.float64)
        self._terminated = np.zeros(num_envs, dtype=bool)
        self._truncated = np.zeros(num_envs, dtype=bool)
        self._step_count = np.zeros(num_envs, dtype=np.int64)
        # float32 and summed in float32, as RewardSum sums the float32 rewards.
        self._episode_reward = np.zeros(num_envs, dtype=np.float32)
        self._bind_envs()
        self._make_specs(obs_dim)
        # Tensors move only when a non-CPU device was asked for.
        self._to_device = self.device is not None and self.device.type != "cpu"

    @property
    def copies_environments(self) -> bool:
        """Whether the builder's seed only seeds the task (:data:`SEEDS_TASK_ONLY`)."""
        return bool(getattr(self.env_fn, SEEDS_TASK_ONLY, False))

    def _build(self, seed: int) -> list[control.Environment]:
        # Environment i is env_fn(seed + i); where only the task's random state
        # depends on the seed, the first one's compiled model is copied.
        first = self.env_fn(seed)
        if self.copies_environments:
            return [first] + [_copy_environment(first, seed + i) for i in range(1, self.num_envs)]
        return [first] + [self.env_fn(seed + i) for i in range(1, self.num_envs)]

    def reseed(self, seed: int) -> None:
        """Makes the batch what ``BatchedDMControlEnv(env_fn, num_envs, seed=seed)`` builds, without rebuilding.

        The next reset starts the episodes a freshly built batch would start
        (environment ``i`` on task seed ``seed + i``). For a builder marked
        :data:`SEEDS_TASK_ONLY` the tasks' random states are re-seeded in place (the
        physics is reset at every episode start); any other builder is called again.
        Unlike ``set_seed``, nothing is reset here: the environment must be reset
        before it steps, as ``Collector`` and ``rollout`` do.
        """
        if self.copies_environments:
            for i, env in enumerate(self._envs):
                _reseed_task(env.task, seed + i)
        else:
            self._envs = self._build(seed)
            self._bind_envs()
        self._step_count.fill(0)
        self._episode_reward.fill(0.0)

    def _bind_envs(self) -> None:
        # What the step loop touches, unpacked once rather than looked up per
        # environment per step.
        limits = [env._step_limit for env in self._envs]
        if self.max_episode_steps is not None:
            limits = [min(limit, self.max_episode_steps) for limit in limits]
        self._step_limits = np.array(limits)
        self._per_env = [
            (env.task, env.physics, env._n_sub_steps, self._obs[i])
            for i, env in enumerate(self._envs)
        ]
        self._physics = [env.physics for env in self._envs]
        steps = [_physics_step(env.physics, env._n_sub_steps) for env in self._envs]
        self._physics_steps = None if not self.fast_paths or None in steps else steps
        layout = {key: columns for key, columns, _ in self._observation_layout(self._envs[0])}
        self._batch_form = batch_form(self._envs, layout) if self.fast_paths else None

    @staticmethod
    def _observation_layout(
        env: control.Environment,
    ) -> list[tuple[str, slice, bool]]:
        # (key, columns, whether the entry has more than one axis to ravel).
        layout = []
        start = 0
        for key, spec in env.observation_spec().items():
            size = int(np.prod(spec.shape, dtype=np.int64))
            layout.append((key, slice(start, start + size), len(spec.shape) > 1))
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

        def bound(value) -> torch.Tensor:
            value = np.broadcast_to(value, action_spec.shape).astype(np.float32)
            return torch.from_numpy(value).expand(action_shape)

        self.action_spec = Bounded(
            low=bound(action_spec.minimum),
            high=bound(action_spec.maximum),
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
                # As StepCounter declares it.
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

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get(_RESET, None)
        if reset is None:
            indices = range(self.num_envs)
            is_init = torch.ones(self.num_envs, 1, dtype=torch.bool)
        else:
            reset = reset.reshape(self.num_envs).cpu()
            indices = np.flatnonzero(reset.numpy())
            is_init = reset.unsqueeze(-1).clone()
        obs_layout = self._obs_layout
        for i in indices:
            task, physics, _, obs_row = self._per_env[i]
            # The body of control.Environment.reset.
            with physics.reset_context():
                task.initialize_episode(physics)
            observation = task.get_observation(physics)
            for key, columns, ravel in obs_layout:
                value = observation[key]
                obs_row[columns] = value.ravel() if ravel else value
            self._step_count[i] = 0
            self._episode_reward[i] = 0.0
        not_done = torch.zeros(self.num_envs, 1, dtype=torch.bool)
        return self._tensordict(
            {
                OBSERVATION: self._observation_tensor(),
                DONE: not_done,
                TERMINATED: not_done.clone(),
                TRUNCATED: not_done.clone(),
                IS_INIT: is_init,
                STEP_COUNT: torch.from_numpy(self._step_count[:, None].copy()),
                EPISODE_REWARD: torch.from_numpy(self._episode_reward[:, None].copy()),
            }
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        partial_steps = tensordict.get(_STEP, None)
        if partial_steps is not None and not partial_steps.all():
            raise NotImplementedError(
                "Partial steps ('_step') are not supported: all environments step."
            )
        # One cast for the batch; set_control would cast each row to float64
        # anyway, so no value changes.
        actions = tensordict.get(ACTION).detach().cpu().numpy().astype(np.float64)
        reward, terminated, truncated = self._reward, self._terminated, self._truncated
        terminated.fill(False)
        truncated.fill(False)
        # control.Environment counts the step, then ends the episode by
        # discount 1.0 once the count reaches the step limit and asks
        # get_termination only otherwise; the counts are advanced for the
        # whole batch here, which is the same since the task never sees them.
        self._step_count += 1
        at_limit = (self._step_count >= self._step_limits).tolist()
        obs_layout = self._obs_layout
        form = self._batch_form
        physics_steps = self._physics_steps
        if physics_steps is not None:
            warnings_before = np.stack([p.data.warning.number for p in self._physics])
        for i, (task, physics, n_sub_steps, obs_row) in enumerate(self._per_env):
            # The body of control.Environment.step, in its order. A diverging
            # simulation raises PhysicsError as physics.step does there: its check
            # of MuJoCo's warnings is made once for the batch, right after the
            # physics. With a batch form, the reward and observation (functions of
            # the physics alone) come after the loop.
            task.before_step(actions[i], physics)
            if physics_steps is None:
                physics.step(n_sub_steps)
            else:
                physics_steps[i]()
            task.after_step(physics)
            if form is None:
                reward[i] = task.get_reward(physics)
                observation = task.get_observation(physics)
                for key, columns, ravel in obs_layout:
                    value = observation[key]
                    obs_row[columns] = value.ravel() if ravel else value
            # As TorchRL's DMControlEnv reads the last TimeStep: a discount
            # close to 1 (the time limit, by default) is a truncation, any
            # other discount a termination.
            if at_limit[i]:
                truncated[i] = True
            else:
                discount = task.get_termination(physics)
                if discount is not None:
                    if np.isclose(discount, 1):
                        truncated[i] = True
                    else:
                        terminated[i] = True
        if physics_steps is not None:
            _check_physics(self._physics, warnings_before)
        if form is not None:
            form.refresh()
            reward[:] = form.reward()
            form.observe(self._obs)
        reward32 = reward.astype(np.float32)
        self._episode_reward += reward32
        return self._tensordict(
            {
                OBSERVATION: self._observation_tensor(),
                REWARD: torch.from_numpy(reward32[:, None]),
                DONE: torch.from_numpy((terminated | truncated)[:, None]),
                TERMINATED: torch.from_numpy(terminated[:, None].copy()),
                TRUNCATED: torch.from_numpy(truncated[:, None].copy()),
                IS_INIT: torch.zeros(self.num_envs, 1, dtype=torch.bool),
                STEP_COUNT: torch.from_numpy(self._step_count[:, None].copy()),
                EPISODE_REWARD: torch.from_numpy(self._episode_reward[:, None].copy()),
            }
        )

    def _step_and_maybe_reset(
        self, tensordict: TensorDictBase
    ) -> tuple[TensorDictBase, TensorDictBase]:
        # EnvBase.step wraps _step in checks and completions that this env's
        # _step output never needs (its done entries are complete, its reward
        # has its shape), and maybe_reset looks for done entries in tensors.
        # Both cost more per step than a cheap environment does, so the
        # Collector's loop goes straight to _step, keeps TorchRL's step_mdp,
        # and resets through the generic path only when an episode ended. An
        # input that carries "next" entries or asks for type checks takes the
        # generic path.
        if self.run_type_checks or NEXT in tensordict.keys():
            return super()._step_and_maybe_reset(tensordict)
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        tensordict.set(NEXT, self._step(tensordict))
        tensordict_ = self._step_mdp(tensordict)
        if self._terminated.any() or self._truncated.any():
            tensordict_ = self.maybe_reset(tensordict_)
        return tensordict, tensordict_

    def _observation_tensor(self) -> torch.Tensor:
        # A fresh tensor each step, as the buffer is overwritten by the next.
        return torch.from_numpy(self._obs.astype(np.float32))

    def _tensordict(self, entries: dict[str, torch.Tensor]) -> TensorDictBase:
        if self._to_device:
            entries = {key: value.to(self.device) for key, value in entries.items()}
        # Every entry is built above with the batch size and dtype of its
        # spec, so the validating constructor would only repeat those checks
        # (TorchRL's brax and mujoco_playground envs do the same).
        return TensorDict._new_unsafe(
            entries, batch_size=self.batch_size, device=self.device
        )

    def _set_seed(self, seed: int | None) -> None:
        # Rebuilding from env_fn seeds whatever the task draws from its seed,
        # and when, without relying on how a task stores its random state.
        # Then a reset, as DMControlEnv._set_seed does, so that the envs are
        # never left mid-episode on the old seeds.
        if seed is None:
            return
        self._envs = self._build(seed)
        self._bind_envs()
        self.reset()
