"""Collection throughput on cartpole swingup: a bare loop against TorchRL paths.

Three ways to collect ``frames`` transitions from ``num_envs`` environments in
one process, each with the same three policies (the library's scripted swing-up
expert, a fixed linear map followed by a clamp, and a 2x256 MLP with a tanh output):

(a) a bare loop: ``suite.load`` environments stepped in Python, observations
    raveled and concatenated into one array, one batched policy call per step,
    resets by hand, transitions written into a reused batch of numpy arrays;
(b) ``torchrl.collectors.Collector`` over ``BatchedDMControlEnv``;
(c) ``Collector`` over ``SerialEnv(num_envs, DMControlEnv)`` with the
    transforms that give it the same entries (TorchRL's stock path).

Warm-up is excluded and every side runs with the same number of torch threads,
under ``torch.no_grad()``. Each measurement is repeated and the best rate kept,
as the machine may be shared; the ratio (b)/(a) is also given per CPU second of
this process, which other processes' load disturbs less than wall time.

Usage:
    python benchmarks/bench_collect.py --frames 50000 --num-envs 16
"""

import argparse
import gc
import time
from collections.abc import Callable

import numpy as np
import torch
import torchrl_il  # noqa: F401, I001 - first: it picks a headless MUJOCO_GL before dm_control loads
from dm_control import suite
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import (
    CatTensors,
    Compose,
    DMControlEnv,
    DoubleToFloat,
    InitTracker,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)

from torchrl_il.envs.batched import BatchedDMControlEnv
from torchrl_il.experts import ScriptedExpert as LibraryExpert
from torchrl_il.experts.scripted import CartpoleSwingupController
from torchrl_il.keys import ACTION, OBSERVATION

DOMAIN, TASK = "cartpole", "swingup"
OBS_DIM, ACTION_DIM = 5, 1
SEED = 0

# Collector options that cost time and buy nothing here. return_same_td: the
# batch lives in a reused buffer, as the bare loop's does, instead of a clone
# per batch; trust_policy: the policy is a TensorDictModule already;
# track_traj_ids: the bare loop keeps done flags, not trajectory ids, and the
# ids cost about 50 us a step (the ends of trajectories are in the done flags).
COLLECTOR_OPTIONS = {
    "return_same_td": True,
    "trust_policy": True,
    "track_traj_ids": False,
}


class LinearExpert(nn.Module):
    """A fixed linear map followed by a clamp: the cost of a scripted expert."""

    def __init__(self, generator: torch.Generator) -> None:
        super().__init__()
        weight = torch.randn(ACTION_DIM, OBS_DIM, generator=generator)
        self.register_buffer("weight", weight)
        self.register_buffer("bias", torch.randn(ACTION_DIM, generator=generator))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        action = nn.functional.linear(observation, self.weight, self.bias)
        return action.clamp(-1.0, 1.0)


class ScriptedExpert(nn.Module):
    """The library's scripted cartpole swing-up expert, the policy that collects demonstrations."""

    def __init__(self) -> None:
        super().__init__()
        self.controller = CartpoleSwingupController()

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.controller(observation)


def make_mlp(generator: torch.Generator) -> nn.Module:
    mlp = nn.Sequential(
        nn.Linear(OBS_DIM, 256),
        nn.ReLU(),
        nn.Linear(256, 256),
        nn.ReLU(),
        nn.Linear(256, ACTION_DIM),
        nn.Tanh(),
    )
    with torch.no_grad():
        for parameter in mlp.parameters():
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * 0.1)
    return mlp


def load_env(seed: int):
    return suite.load(DOMAIN, TASK, task_kwargs={"random": seed})


def flat_observation(observation) -> np.ndarray:
    return np.concatenate([np.ravel(value) for value in observation.values()])


class Rate:
    """Frames per wall second and per CPU second of this process."""

    def __init__(self) -> None:
        # Setup leaves some 400k objects to the cycle collector, and one full
        # collection of them costs about 0.3 s, landing on whichever side
        # happens to trigger it: out of the count, on every side.
        gc.collect()
        gc.freeze()
        self._wall = time.perf_counter()
        self._cpu = time.process_time()

    def stop(self, frames: int) -> tuple[float, float]:
        wall = time.perf_counter() - self._wall
        cpu = time.process_time() - self._cpu
        gc.unfreeze()
        return frames / wall, frames / cpu


@torch.no_grad()
def bare_loop(
    policy: nn.Module, num_envs: int, frames: int, steps_per_batch: int
) -> tuple[float, float]:
    """Frames per wall and CPU second of (a); the first batch is warm-up."""
    envs = [load_env(SEED + i) for i in range(num_envs)]
    observation = np.stack([flat_observation(env.reset().observation) for env in envs])
    next_observation = np.empty_like(observation)
    batch = {
        "observation": np.empty((steps_per_batch, num_envs, OBS_DIM), np.float32),
        "action": np.empty((steps_per_batch, num_envs, ACTION_DIM), np.float32),
        "reward": np.empty((steps_per_batch, num_envs), np.float32),
        "next_observation": np.empty((steps_per_batch, num_envs, OBS_DIM), np.float32),
        "done": np.empty((steps_per_batch, num_envs), bool),
    }

    def collect_batch() -> None:
        for t in range(steps_per_batch):
            observation32 = observation.astype(np.float32)
            batch["observation"][t] = observation32
            action = policy(torch.from_numpy(observation32)).numpy()
            batch["action"][t] = action
            for i, env in enumerate(envs):
                timestep = env.step(action[i])
                batch["reward"][t, i] = timestep.reward
                next_observation[i] = flat_observation(timestep.observation)
                batch["done"][t, i] = timestep.last()
                if timestep.last():
                    observation[i] = flat_observation(env.reset().observation)
                else:
                    observation[i] = next_observation[i]
            batch["next_observation"][t] = next_observation

    collect_batch()
    batches = -(-frames // (num_envs * steps_per_batch))
    rate = Rate()
    for _ in range(batches):
        collect_batch()
    return rate.stop(batches * num_envs * steps_per_batch)


def collector_rate(
    make_env: Callable[[], object],
    policy: nn.Module,
    frames: int,
    frames_per_batch: int,
    options: dict,
) -> tuple[float, float]:
    """Frames per wall and CPU second of a Collector; the first batch is warm-up.

    The scripted expert runs as the library's own expert module (what collects
    demonstrations); the other policies as ``TensorDictModule``s.
    """
    env = make_env()
    if isinstance(policy, ScriptedExpert):
        module = LibraryExpert(policy.controller, env.action_spec, action_key=ACTION)
    else:
        module = TensorDictModule(policy, in_keys=[OBSERVATION], out_keys=[ACTION])
    collector = Collector(
        env, module, frames_per_batch=frames_per_batch, total_frames=-1, **options
    )
    batches = iter(collector)
    next(batches)
    collected = 0
    rate = Rate()
    while collected < frames:
        collected += next(batches).numel()
    result = rate.stop(collected)
    collector.shutdown()
    return result


def batched_env(num_envs: int) -> BatchedDMControlEnv:
    return BatchedDMControlEnv(load_env, num_envs, seed=SEED)


def serial_env(num_envs: int) -> TransformedEnv:
    env = TransformedEnv(
        SerialEnv(num_envs, lambda: DMControlEnv(DOMAIN, TASK)),
        Compose(
            DoubleToFloat(),
            CatTensors(in_keys=["position", "velocity"], out_key=OBSERVATION),
            InitTracker(),
            StepCounter(),
            RewardSum(),
        ),
    )
    env.set_seed(SEED)
    return env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50_000, help="frames timed for (a) and (b)")
    parser.add_argument(
        "--serial-frames", type=int, default=5_000, help="frames timed for (c); 0 skips it"
    )
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--steps-per-batch", type=int, default=64, help="steps per env in a batch")
    parser.add_argument("--threads", type=int, default=1, help="torch threads on every side")
    parser.add_argument("--repeats", type=int, default=3, help="the best of this many runs counts")
    parser.add_argument(
        "--stock-collector",
        action="store_true",
        help="run the Collectors with their default options, not COLLECTOR_OPTIONS",
    )
    args = parser.parse_args()
    options = {} if args.stock_collector else COLLECTOR_OPTIONS

    generator = torch.Generator().manual_seed(SEED)
    policies = {
        "scripted expert": ScriptedExpert(),
        "linear expert": LinearExpert(generator),
        "2x256 MLP": make_mlp(generator),
    }
    frames_per_batch = args.num_envs * args.steps_per_batch
    sides = {
        "a": lambda policy: bare_loop(policy, args.num_envs, args.frames, args.steps_per_batch),
        "b": lambda policy: collector_rate(
            lambda: batched_env(args.num_envs), policy, args.frames, frames_per_batch, options
        ),
    }
    if args.serial_frames:
        sides["c"] = lambda policy: collector_rate(
            lambda: serial_env(args.num_envs),
            policy,
            args.serial_frames,
            frames_per_batch,
            options,
        )

    header = (
        f"{'policy':<16} {'(a) bare loop':>14} {'(b) batched':>12} {'(c) serial':>11}"
        f" {'(b)/(a)':>8} {'(b)/(a) cpu':>12}"
    )
    lines = [
        f"cartpole_swingup, {args.num_envs} envs in one process, {args.threads} torch "
        f"thread(s), frames/s (wall), best of {args.repeats}, Collector options: "
        f"{options or 'defaults'}",
        header,
        "-" * len(header),
    ]
    for name, policy in policies.items():
        rates = {side: [] for side in sides}
        for _ in range(args.repeats):
            # Interleaved, so that a slow spell of the machine hits every side.
            for side, run in sides.items():
                # SerialEnv gives threads back to torch when it closes.
                torch.set_num_threads(args.threads)
                rates[side].append(run(policy))
        wall = {side: max(rate[0] for rate in rates[side]) for side in sides}
        if name == "scripted expert":
            bare_expert = wall["a"]
        cpu = {side: max(rate[1] for rate in rates[side]) for side in sides}
        serial = f"{wall['c']:>11.0f}" if "c" in wall else f"{'-':>11}"
        lines.append(
            f"{name:<16} {wall['a']:>14.0f} {wall['b']:>12.0f} {serial}"
            f" {wall['b'] / wall['a']:>8.2f} {cpu['b'] / cpu['a']:>12.2f}"
        )
    # The library's own entry point, end to end: env construction, the Collector,
    # copying each batch out and the episode bookkeeping.
    from torchrl_il.collectors import collect_demonstrations
    from torchrl_il.envs import make_env
    from torchrl_il.experts import make_expert

    torch.set_num_threads(args.threads)
    expert = make_expert("cartpole_swingup", action_spec=make_env("cartpole_swingup").action_spec)
    episodes = max(args.num_envs, 16 * round(args.frames / 16_000))
    rate = Rate()
    demos = collect_demonstrations("cartpole_swingup", expert, episodes, num_envs=args.num_envs)
    wall, _ = rate.stop(len(demos))
    lines.append(
        f"collect_demonstrations({episodes} episodes, {args.num_envs} envs), end to end: "
        f"{wall:.0f} frames/s ({wall / bare_expert:.2f} of (a) with the scripted expert)"
    )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
