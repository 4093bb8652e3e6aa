"""The batched environments of one run, built once and re-seeded for each use."""

from __future__ import annotations

from torchrl.envs import EnvBase

from torchrl_il.envs.make import make_env, reseed_batch

__all__ = ["EnvPool"]


class EnvPool:
    """Hands out a run's batched environments, building each shape once.

    A run evaluates on the same seeds after every round and collects each round on
    seeds of its own, always with batches of the same few sizes. Building a batch
    compiles a MuJoCo model (about 80 ms for cartpole, more for the locomotion
    tasks), so the pool keeps one :class:`~torchrl_il.envs.BatchedDMControlEnv` per
    ``(task, num_envs, max_episode_steps)`` and re-seeds it for each use
    (:meth:`~torchrl_il.envs.BatchedDMControlEnv.reseed`): what it hands out is what
    ``make_env(task, seed=seed, num_envs=num_envs, max_episode_steps=...)`` would
    build, without the build. A TorchRL task's batch is re-seeded through its
    environments' ``set_seed`` (:func:`~torchrl_il.envs.make.reseed_batch`).

    One user at a time: an environment handed out must be done with before the
    next :meth:`get` of the same shape. The pool closes its environments on
    :meth:`close` (or at the end of a ``with`` block).

    Attributes:
        builds: how many environments the pool built.

    Example:
        >>> pool = EnvPool()
        >>> a = pool.get("cartpole_swingup", seed=0, num_envs=2)
        >>> b = pool.get("cartpole_swingup", seed=7, num_envs=2)
        >>> a is b, pool.builds
        (True, 1)
        >>> pool.close()
    """

    def __init__(self) -> None:
        self._envs: dict[tuple[str, int, int | None], EnvBase] = {}
        self.builds = 0

    def get(self, task: str, *, seed: int, num_envs: int, max_episode_steps: int | None = None) -> EnvBase:
        """The batch of ``num_envs`` environments of ``task`` on task seeds ``seed + i``, ready to reset."""
        key = (task, num_envs, max_episode_steps)
        env = self._envs.get(key)
        if env is None:
            env = make_env(task, seed=seed, num_envs=num_envs, max_episode_steps=max_episode_steps)
            self._envs[key] = env
            self.builds += 1
        else:
            reseed_batch(env, seed)
        return env

    def close(self) -> None:
        """Closes every environment of the pool."""
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
