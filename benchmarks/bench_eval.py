"""Evaluation against collection, in frames per second, with the expert labelling every step.

The same work on both sides: a 2x256 Gaussian learner drives ``num_envs``
environments of a task (its deterministic rule), the task's scripted expert labels
every visited state, for ``steps`` steps of each environment, one torch thread.

(a) collection: a DAgger round with the learner in control (``beta = 0``), through
    :func:`~torchrl_il.collectors.collect_rollouts` on an environment of the run's
    :class:`~torchrl_il.envs.EnvPool`;
(b) evaluation: :func:`~torchrl_il.evaluation.evaluate` with the expert, on the same
    pool (what a run does after every round);
(c) the evaluation loop of the code before, for reference: TorchRL's ``env.rollout``
    of the learner followed by the expert through their TensorDict interfaces, on a
    batch built for it (with this code's batched environment, so the environment's own
    speed-ups are in it too).

Each side is repeated and its best rate kept (the machine may be shared).

Usage:
    python benchmarks/bench_eval.py --task cartpole_swingup --num-envs 10 --steps 1000 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import time

import torch
from tensordict.nn import TensorDictSequential

from torchrl_il import keys
from torchrl_il.collectors import MixturePolicy, collect_rollouts
from torchrl_il.envs import EnvPool, make_env
from torchrl_il.evaluation import evaluate, rollout
from torchrl_il.experts import make_expert
from torchrl_il.io import write_doc_section
from torchrl_il.policies import make_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--doc", default=None, help="also write the output as a section of this page")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    task, n, steps = args.task, args.num_envs, args.steps
    spec = make_env(task).action_spec
    obs_spec = make_env(task).observation_spec[keys.OBSERVATION]
    learner = make_policy("gaussian", obs_spec, spec)
    expert = make_expert(task, action_spec=spec)
    pool = EnvPool()
    frames = n * steps

    def collection() -> None:
        mixture = MixturePolicy(expert, learner, action_spec=spec, beta=0.0, generator=torch.Generator())
        env = pool.get(task, seed=100, num_envs=n, max_episode_steps=steps)
        with torch.no_grad():
            collect_rollouts(env, mixture, n, episode_steps=steps)

    def evaluation() -> None:
        evaluate(learner, pool.get(task, seed=0, num_envs=n), task=task, expert=expert, max_steps=steps)

    def before() -> None:
        rollout(make_env(task, seed=0, num_envs=n), TensorDictSequential(learner, expert), max_steps=steps)

    sides = {"(a) collection: collect_rollouts, learner driving, expert labelling": collection,
             "(b) evaluation: evaluate with the expert": evaluation,
             "(c) the loop before: env.rollout of learner + expert, batch built": before}
    for side in sides.values():  # warm-up: builds the pool's environments, first calls
        side()
    best = dict.fromkeys(sides, 0.0)
    for _ in range(args.repeats):
        for name, side in sides.items():
            start = time.perf_counter()
            side()
            best[name] = max(best[name], frames / (time.perf_counter() - start))
    lines = [f"{task}, {n} envs x {steps} steps, 2x256 Gaussian learner, scripted expert labelling every step, "
             f"1 torch thread, frames/s (wall), best of {args.repeats}"]
    collect_rate = best[next(iter(sides))]
    for name, rate in best.items():
        lines.append(f"  {name:70s} {rate:8.0f} frames/s  {rate / collect_rate:5.2f} of (a)")
    lines.append(f"nproc: {os.cpu_count()}, load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("\n".join(lines))
    if args.doc:
        command = (f"python benchmarks/bench_eval.py --task {task} --num-envs {n} --steps {steps} "
                   f"--repeats {args.repeats}")
        write_doc_section(args.doc, "evaluation-speed", "\n".join(
            ["## Evaluation against collection, frames per second", "", "```", f"$ {command}", *lines, "```"]))


if __name__ == "__main__":
    main()
