"""Interactive collection throughput: the expert labels every step of a mixed rollout.

The work, on cartpole swing-up with ``--workers`` processes of ``--num-envs``
environments each: at every step a 2x256 MLP learner acts, the scripted expert
labels the same states, a per-environment coin with probability ``beta`` picks
whose action is executed, and the transition (observation, both actions, the
executed one, who acted, reward, next observation, done) is recorded.

(a) the library: ``MultiSyncCollector`` over ``BatchedDMControlEnv`` with
    :class:`~torchrl_il.collectors.MixturePolicy` (``make_multiprocess_collector``,
    what ``algo.workers > 0`` uses);
(b) TorchRL's stock path: ``MultiSyncCollector`` over
    ``SerialEnv(num_envs, DMControlEnv)`` with the transforms that give it the
    same entries, running the same ``MixturePolicy``;
(c) a bare loop: the same number of processes, each stepping ``suite.load``
    environments in Python with one batched learner call, one batched expert call
    and one coin draw per step, writing transitions into reused numpy arrays.

Each side runs its own warm-up batch before the clock starts; the best of
``--repeats`` measurements is kept, as the machine may be shared.

With ``--paths``, the collection paths of ``algo.collector`` instead, on one batch of
``--episodes`` episodes of ``--episode-steps`` steps over ``--num-envs`` environments in
all (what a round collects, :func:`~torchrl_il.collectors.collect_rollouts`): in this
process (TorchRL's ``Collector``, the baseline), ``MultiSyncCollector`` over
``--workers`` processes and ``DistributedCollector(launcher="mp")`` over as many. Each
figure counts the whole call, the workers' start included, as a round pays it; the
three datasets are checked to be the same.

Usage:
    python benchmarks/bench_interactive.py --frames 64000 --workers 2 --num-envs 16
    python benchmarks/bench_interactive.py --paths --episodes 32 --episode-steps 250 --workers 2 --num-envs 16
"""

import argparse
import functools
import multiprocessing as mp
import time

import numpy as np
import torch
import torchrl_il  # noqa: F401, I001 - first: it picks a headless MUJOCO_GL before dm_control loads
from dm_control import suite
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import MultiSyncCollector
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

from torchrl_il.collectors import MixturePolicy, add_primers, make_multiprocess_collector
from torchrl_il.envs import make_env
from torchrl_il.experts import make_expert
from torchrl_il.experts.scripted import CartpoleSwingupController
from torchrl_il.io import write_benchmark_section
from torchrl_il.keys import ACTION, OBSERVATION

TASK = "cartpole_swingup"
OBS_DIM, ACTION_DIM = 5, 1
BETA = 0.5
STEPS_PER_BATCH = 250


def make_mlp() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(OBS_DIM, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                         nn.Linear(256, ACTION_DIM), nn.Tanh())


def make_mixture() -> MixturePolicy:
    spec = make_env(TASK).action_spec
    learner = TensorDictModule(make_mlp(), in_keys=[OBSERVATION], out_keys=[ACTION])
    expert = make_expert(TASK, action_spec=spec)
    return MixturePolicy(expert, learner, action_spec=spec, beta=BETA)


def stock_env(seed: int, num_envs: int, policy):
    def one():
        base = DMControlEnv("cartpole", "swingup")
        return TransformedEnv(base, Compose(
            CatTensors(in_keys=list(base.observation_spec.keys()), out_key=OBSERVATION, del_keys=True),
            DoubleToFloat(), StepCounter(), RewardSum(), InitTracker()))
    env = SerialEnv(num_envs, one)
    env.set_seed(seed)
    return add_primers(env, policy)


def collector_rate(collector, frames: int) -> float:
    batches = iter(collector)
    next(batches)  # warm-up: workers started, first batch compiled in
    collected, start = 0, time.perf_counter()
    while collected < frames:
        collected += next(batches).numel()
    rate = collected / (time.perf_counter() - start)
    collector.shutdown()
    return rate


def library_rate(frames: int, workers: int, num_envs: int) -> float:
    policy = make_mixture()
    collector = make_multiprocess_collector(TASK, policy, workers=workers, num_envs=num_envs,
                                            frames_per_batch=workers * num_envs * STEPS_PER_BATCH,
                                            generator_seed=0)
    return collector_rate(collector, frames)


def stock_rate(frames: int, workers: int, num_envs: int) -> float:
    policy = make_mixture()
    collector = MultiSyncCollector(
        [functools.partial(stock_env, 100 * w, num_envs, policy) for w in range(workers)], policy,
        frames_per_batch=workers * num_envs * STEPS_PER_BATCH, total_frames=-1, cat_results="stack",
    )
    return collector_rate(collector, frames)


def flat(observation) -> np.ndarray:
    return np.concatenate([np.ravel(v) for v in observation.values()])


@torch.no_grad()
def bare_worker(seed: int, num_envs: int, frames: int, barrier, queue) -> None:
    torch.set_num_threads(1)
    learner, expert = make_mlp(), CartpoleSwingupController()
    generator = torch.Generator().manual_seed(seed)
    envs = [suite.load("cartpole", "swingup", task_kwargs={"random": seed + i}) for i in range(num_envs)]
    obs = np.stack([flat(env.reset().observation) for env in envs])
    batch = {k: np.empty((STEPS_PER_BATCH, num_envs, d), np.float32) for k, d in (
        ("observation", OBS_DIM), ("action", ACTION_DIM), ("expert_action", ACTION_DIM),
        ("learner_action", ACTION_DIM), ("next_observation", OBS_DIM))}
    reward = np.empty((STEPS_PER_BATCH, num_envs), np.float32)
    done = np.empty((STEPS_PER_BATCH, num_envs), bool)
    acted = np.empty((STEPS_PER_BATCH, num_envs), bool)

    def collect_batch() -> None:
        for t in range(STEPS_PER_BATCH):
            o32 = torch.from_numpy(obs.astype(np.float32))
            learner_action = learner(o32)
            expert_action = expert(o32).clamp(-1, 1)
            coin = torch.rand(num_envs, 1, generator=generator) < BETA
            action = torch.where(coin, expert_action, learner_action).numpy()
            batch["observation"][t] = o32.numpy()
            batch["learner_action"][t], batch["expert_action"][t] = learner_action.numpy(), expert_action.numpy()
            batch["action"][t], acted[t] = action, coin.squeeze(-1).numpy()
            for i, env in enumerate(envs):
                ts = env.step(action[i])
                reward[t, i], done[t, i] = ts.reward, ts.last()
                batch["next_observation"][t, i] = flat(ts.observation)
                obs[i] = flat(env.reset().observation) if ts.last() else batch["next_observation"][t, i]

    collect_batch()  # warm-up
    barrier.wait()
    start = time.perf_counter()
    collected = 0
    while collected < frames:
        collect_batch()
        collected += num_envs * STEPS_PER_BATCH
    queue.put((collected, start, time.perf_counter()))


def bare_rate(frames: int, workers: int, num_envs: int) -> float:
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(workers), ctx.Queue()
    procs = [ctx.Process(target=bare_worker, args=(100 * w, num_envs, frames // workers, barrier, queue))
             for w in range(workers)]
    for p in procs:
        p.start()
    out = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    total = sum(o[0] for o in out)
    return total / (max(o[2] for o in out) - min(o[1] for o in out))


def _same_transitions(a, b) -> bool:
    """The same keys, steps, episodes and coins exactly, the same values up to float rounding
    (BLAS rounds the learner's matrix products by the number of rows a process steps)."""
    if set(a.keys(True, True)) != set(b.keys(True, True)):
        return False
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        if x.shape != y.shape:
            return False
        if not (torch.allclose(x, y, rtol=1e-5, atol=1e-5) if x.is_floating_point() else torch.equal(x, y)):
            return False
    return True


def path_rates(episodes: int, episode_steps: int, workers: int, num_envs: int, repeats: int) -> list[str]:
    """Frames per second of one round's collection by each ``algo.collector`` path, and a content check."""
    from torchrl_il.collectors import collect_rollouts

    policy = make_mixture()
    paths = {"in this process (Collector), the baseline": {"workers": 0},
             f"distributed (DistributedCollector mp, {workers} workers)": {"workers": workers,
                                                                          "collector": "distributed"},
             f"multi_sync (MultiSyncCollector, {workers} workers)": {"workers": workers, "collector": "multi_sync"}}
    rates, datasets = {}, {}
    for name, options in paths.items():
        best = 0.0
        for _ in range(repeats):
            start = time.perf_counter()
            data = collect_rollouts(TASK, policy, episodes, episode_steps=episode_steps, seed=0, num_envs=num_envs,
                                    generator_seed=0, **options)
            best = max(best, data.shape[0] / (time.perf_counter() - start))
        rates[name], datasets[name] = best, data
    baseline = next(iter(datasets.values()))
    same = all(_same_transitions(d, baseline) for d in datasets.values())
    lines = [f"cartpole_swingup, one round: {episodes} episodes x {episode_steps} steps on {num_envs} envs in all, "
             f"learner 2x256 MLP, scripted expert labelling every step, beta={BETA}, workers' start included, "
             f"best of {repeats}"]
    first = next(iter(rates.values()))
    for name, rate in rates.items():
        lines.append(f"  {name:<60s} {rate:8.0f} frames/s   {rate / first:5.2f} of the baseline")
    lines.append(f"  the same {baseline.shape[0]} transitions on every path (values up to float rounding): {same}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=64_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--doc", default=None, help="also write the output as a section of this page")
    parser.add_argument("--paths", action="store_true", help="compare the algo.collector paths on one round")
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--episode-steps", type=int, default=250)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.paths:
        lines = path_rates(args.episodes, args.episode_steps, args.workers, args.num_envs, args.repeats)
        print("\n".join(lines))
        if args.doc:
            command = (f"python benchmarks/bench_interactive.py --paths --episodes {args.episodes} --episode-steps "
                       f"{args.episode_steps} --workers {args.workers} --num-envs {args.num_envs} "
                       f"--repeats {args.repeats} --doc {args.doc}")
            write_benchmark_section(args.doc, "collection-paths", "Collection paths, frames per second", command, lines)
        return
    sides = {
        "(c) bare dm-control loops": bare_rate,
        "(a) library: MultiSyncCollector + BatchedDMControlEnv + MixturePolicy": library_rate,
        "(b) stock TorchRL: MultiSyncCollector + SerialEnv(DMControlEnv) + MixturePolicy": stock_rate,
    }
    rates = {name: max(fn(args.frames, args.workers, args.num_envs) for _ in range(args.repeats))
             for name, fn in sides.items()}
    lines = [f"cartpole_swingup, {args.workers} worker processes x {args.num_envs} envs, learner 2x256 MLP, "
             f"scripted expert labelling every step, beta={BETA}, {args.frames} frames, best of {args.repeats}"]
    bare = rates["(c) bare dm-control loops"]
    for name, rate in rates.items():
        lines.append(f"  {name:<80s} {rate:8.0f} frames/s   {rate / bare:5.2f} of bare")
    print("\n".join(lines))
    if args.doc:
        command = (f"python benchmarks/bench_interactive.py --frames {args.frames} --workers {args.workers} "
                   f"--num-envs {args.num_envs} --repeats {args.repeats} --doc {args.doc}")
        write_benchmark_section(args.doc, "interactive-collection", "Interactive collection frames per second", command,
                                lines)


if __name__ == "__main__":
    main()
