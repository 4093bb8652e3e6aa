"""Every policy head's cost: acting latency per step and training updates per second, in one run.

Each registered head (``torchrl_il.policies.POLICIES``) is built at the same hidden widths
for the same task's specs and:

- acts under the deterministic rule, as evaluation does (``LabelledPolicy``: the plain
  mode function where the head has one, its TensorDict interface otherwise), on a batch
  of 1 and of ``--num-envs`` environments, in the steady state of an episode (the state
  a latent or diffusion head holds carried from the first step, ``"is_init"`` unset);
  one call per step, no environment, without gradients;
- trains with its own loss (``make_loss``) in ``BCTrainer`` (eager, fused Adam, batch
  ``--batch-size`` from a buffer of random transitions inside the bounds).

The heads run interleaved, in ``--repeats`` blocks, so that load from other processes hits
them alike; the table reports the median over blocks. Nothing is written to disk.

Usage:
    python benchmarks/bench_heads.py --threads 1 --repeats 3
    python benchmarks/bench_heads.py --threads 1 --repeats 3 --doc docs/benchmarks.md  # also the page's section
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

from torchrl_il import keys
from torchrl_il.envs import make_env
from torchrl_il.envs.registry import action_bounds
from torchrl_il.evaluation.evaluate import LabelledPolicy
from torchrl_il.io import write_benchmark_section
from torchrl_il.objectives import make_loss
from torchrl_il.policies import POLICIES, make_policy
from torchrl_il.trainers import BCTrainer, make_replay_buffer


def _steady_state(policy, observation: torch.Tensor) -> TensorDict:
    """A step's TensorDict in the middle of an episode: the state of its first step carried over."""
    batch = observation.shape[:-1]
    td = TensorDict({keys.OBSERVATION: observation, keys.IS_INIT: torch.ones(*batch, 1, dtype=torch.bool)}, batch)
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        policy(td)
    for key in policy.out_keys:
        if isinstance(key, tuple) and key[0] == keys.NEXT:
            td.set(key[1:], td.get(key))
    td.set(keys.IS_INIT, torch.zeros(*batch, 1, dtype=torch.bool))
    return td


def acting_us(policy, observation_spec, num_envs: int, calls: int) -> float:
    """Microseconds per deterministic action of ``num_envs`` environments."""
    generator = torch.Generator().manual_seed(0)
    observation = torch.randn(num_envs, *observation_spec.shape, generator=generator)
    step = LabelledPolicy(policy)
    td = _steady_state(policy, observation)
    with torch.no_grad():
        for _ in range(max(3, calls // 10)):
            step(td)
        start = time.perf_counter()
        for _ in range(calls):
            step(td)
    return (time.perf_counter() - start) / calls * 1e6


def _transitions(observation_spec, action_spec, n: int) -> TensorDict:
    generator = torch.Generator().manual_seed(0)
    low, high = action_bounds(action_spec)
    return TensorDict({
        keys.OBSERVATION: torch.randn(n, *observation_spec.shape, generator=generator),
        keys.EXPERT_ACTION: low + (high - low) * torch.rand(n, *action_spec.shape, generator=generator),
    }, [n])


def updates_per_s(trainer: BCTrainer, steps: int) -> float:
    start = time.perf_counter()
    trainer.train(steps)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="point_mass_obstacle", help="the task whose specs the heads are built for")
    parser.add_argument("--num-cells", type=int, nargs="+", default=[256, 256], help="hidden widths of every head")
    parser.add_argument("--num-envs", type=int, default=30, help="environments of the batched acting step")
    parser.add_argument("--batch-size", type=int, default=256, help="transitions per gradient step")
    parser.add_argument("--calls", type=int, default=200, help="acting calls timed per block")
    parser.add_argument("--steps", type=int, default=200, help="gradient steps timed per block")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved blocks")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--doc", default=None, help="also write the output as a section of this page")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # quiet: no storage-initialised lines
    torch.manual_seed(0)
    env = make_env(args.task)
    observation_spec, action_spec = env.observation_spec[keys.OBSERVATION], env.action_spec
    env.close()

    heads = list(POLICIES)
    policies = {name: make_policy(name, observation_spec, action_spec, num_cells=list(args.num_cells))
                for name in heads}
    data = _transitions(observation_spec, action_spec, 10_000)
    trainers = {}
    for name, policy in policies.items():
        loss = make_loss(policy)
        trainers[name] = BCTrainer(loss, make_replay_buffer(data, loss, batch_size=args.batch_size), progress=False)
        trainers[name].train(20)  # warm-up, and the acting weights moved from their initialization
        policies[name].eval()
    results: dict[str, dict[str, list[float]]] = {name: {"one": [], "many": [], "train": []} for name in heads}
    for _ in range(args.repeats):
        for name in heads:
            policy = policies[name]
            results[name]["one"].append(acting_us(policy, observation_spec, 1, args.calls))
            results[name]["many"].append(acting_us(policy, observation_spec, args.num_envs, args.calls))
            policy.train()
            results[name]["train"].append(updates_per_s(trainers[name], args.steps))
            policy.eval()

    lines = [
        f"# Policy heads on {args.task} (observation {tuple(observation_spec.shape)}, action "
        f"{tuple(action_spec.shape)}), hidden widths {args.num_cells}, each head's defaults otherwise",
        f"# torch {torch.__version__}, {args.threads} thread(s), {platform.processor() or platform.machine()}, "
        f"nproc {os.cpu_count()}, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}",
        f"# acting: deterministic rule, one call per step, median of {args.repeats} blocks of {args.calls} calls; "
        f"training: BCTrainer, eager, batch {args.batch_size}, median of {args.repeats} blocks of {args.steps} steps",
    ]
    header = f"{'head':<16}{'act, 1 env (us/step)':>24}{f'act, {args.num_envs} envs (us/step)':>26}" \
             f"{'train (updates/s)':>20}"
    lines += [header, "-" * len(header)]
    for name in heads:
        row = results[name]
        lines.append(f"{name:<16}{statistics.median(row['one']):>24.0f}{statistics.median(row['many']):>26.0f}"
                     f"{statistics.median(row['train']):>20.0f}")
    print("\n".join(lines))
    if args.doc:
        command = (f"python benchmarks/bench_heads.py --task {args.task} --num-cells "
                   f"{' '.join(map(str, args.num_cells))} --num-envs {args.num_envs} --batch-size {args.batch_size} "
                   f"--calls {args.calls} --steps {args.steps} --repeats {args.repeats} --threads {args.threads} "
                   f"--doc {args.doc}")
        write_benchmark_section(args.doc, "policy-heads", "Policy heads: acting latency and training speed",
                                command, lines)

if __name__ == "__main__":
    main()
