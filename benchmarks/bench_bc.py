"""Behavioral cloning gradient steps per second: a bare PyTorch loop against ``BCTrainer``.

Both sides train a 2x256 ReLU MLP that outputs the loc and (biased-softplus) scale
of a tanh-squashed Gaussian, on the negative log-likelihood of labels shrunk 1e-3
of the half-range inside the bounds, with batch 256 drawn uniformly from the same
in-memory dataset. The bare loop is plain eager PyTorch with ``torch.optim.Adam``;
the library side is ``BCTrainer.train`` on ``BehaviorCloningLoss`` around
``make_gaussian_policy``, in several configurations down to the fastest one.

The headline is (b), ``BCTrainer(compile=True)`` in float32, against (a): the whole
gradient step (gathering, loss, gradient, Adam update) runs as one compiled graph.
The bfloat16 pair runs both sides with oneDNN computing float32 matrix products
in bfloat16, so that each comparison is at one precision.

Variants run interleaved, in blocks, so that load from other processes hits all of
them alike; the table reports the median rate over blocks and the ratio to the bare
loop (median of the per-round ratios). Warm-up steps, compilation included, are not
timed; compilation time is reported.

Usage:
    python benchmarks/bench_bc.py --steps 3000 --threads 1
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torch import nn
from torch.nn import functional as F
from torchrl.data import Bounded, Unbounded

from torchrl_il.objectives import BehaviorCloningLoss
from torchrl_il.policies import make_gaussian_policy
from torchrl_il.trainers import BCTrainer, make_replay_buffer, matmul_precision

DATASET_SIZE = 100_000
LABEL_MARGIN = 1e-3
SCALE_LB = 1e-4
# biased_softplus_1.0: softplus(x + bias) + min_val equals 1 at x = 0.
SCALE_MIN = 0.01
SCALE_BIAS = math.log(math.expm1(1.0 - SCALE_MIN))


class Standardize(nn.Module):
    """``(x - loc) / scale`` with fixed statistics, as the library's input normalizer."""

    def __init__(self, x: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("loc", x.mean(0))
        self.register_buffer("scale", x.std(0).clamp_min(1e-2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.loc) / self.scale


def make_dataset(n: int, obs_dim: int, act_dim: int, seed: int = 0) -> TensorDict:
    """Random observations; labels partly bang-bang (exactly on the bounds), partly interior."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=gen)
    action = torch.rand(n, act_dim, generator=gen) * 2 - 1
    action = torch.where(action.abs() > 0.5, action.sign(), action)
    return TensorDict({"observation": obs, "expert_action": action}, [n])


def bare_loop(data: TensorDict, batch_size: int, act_dim: int) -> Callable[[int], None]:
    """The same update written directly in eager PyTorch."""
    obs, target = data["observation"], data["expert_action"]
    net = nn.Sequential(
        Standardize(obs),
        nn.Linear(obs.shape[-1], 256),
        nn.ReLU(),
        nn.Linear(256, 256),
        nn.ReLU(),
        nn.Linear(256, 2 * act_dim),
    )
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    low, high = -1.0, 1.0
    inset = LABEL_MARGIN * (high - low) / 2

    def run(steps: int) -> None:
        for _ in range(steps):
            idx = torch.randint(obs.shape[0], (batch_size,))
            loc, raw_scale = net(obs[idx]).chunk(2, -1)
            scale = (F.softplus(raw_scale + SCALE_BIAS) + SCALE_MIN).clamp_min(SCALE_LB)
            pre_tanh = torch.atanh(target[idx].clamp(low + inset, high - inset))
            log_prob = (
                -0.5 * ((pre_tanh - loc) / scale).pow(2)
                - scale.log()
                - 0.5 * math.log(2 * math.pi)
                - 2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))
            ).sum(-1)
            loss = -log_prob.mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    return run


def in_bf16(run: Callable[[int], None]) -> Callable[[int], None]:
    """``run`` with oneDNN computing float32 matrix products in bfloat16."""

    def wrapped(steps: int) -> None:
        with matmul_precision("bfloat16"):
            run(steps)

    return wrapped


def make_trainer(data: TensorDict, batch_size: int, **options) -> BCTrainer:
    obs_dim, act_dim = data["observation"].shape[-1], data["expert_action"].shape[-1]
    direct = options.pop("direct", True)
    policy = make_gaussian_policy(Unbounded(shape=(obs_dim,)), Bounded(-1, 1, shape=(act_dim,)))
    loss = BehaviorCloningLoss(policy, label_margin=LABEL_MARGIN, direct=direct)
    return BCTrainer(loss, make_replay_buffer(data, loss, batch_size=batch_size), progress=False, **options)


def replay_buffer_loop(trainer: BCTrainer) -> Callable[[int], None]:
    """Sampling through ``buffer.sample()`` and the TensorDict loss: the trainer's former step."""

    def run(steps: int) -> None:
        for _ in range(steps):
            out = trainer.loss_module(trainer.buffer.sample())
            trainer.optimizer.zero_grad(set_to_none=True)
            out["loss_bc"].backward()
            trainer.optimizer.step()

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per variant")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--obs-dim", type=int, default=5)
    parser.add_argument("--act-dim", type=int, default=1)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--block", type=int, default=250, help="steps per timed block")
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--skip-intermediate", action="store_true", help="no (c) variants")
    parser.add_argument("--skip-bf16", action="store_true", help="no bfloat16 pair")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = make_dataset(DATASET_SIZE, args.obs_dim, args.act_dim)
    bs = args.batch_size

    bare = "(a) bare eager PyTorch, Adam"
    fastest = "(b) BCTrainer compiled"
    variants: dict[str, Callable[[int], None]] = {bare: bare_loop(data, bs, args.act_dim)}
    variants[fastest] = make_trainer(data, bs, compile=True).train
    if not args.skip_intermediate:
        old = make_trainer(data, bs, direct=False)
        variants["(c) buffer.sample + TensorDict loss, fused Adam"] = replay_buffer_loop(old)
        variants["(c) BCTrainer eager, TensorDict loss"] = make_trainer(data, bs, direct=False).train
        variants["(c) BCTrainer eager"] = make_trainer(data, bs).train
    if not args.skip_bf16:
        variants["(a16) bare eager PyTorch, Adam, bf16 matmul"] = in_bf16(bare_loop(data, bs, args.act_dim))
        variants["(b16) BCTrainer compiled, bf16 matmul"] = make_trainer(
            data, bs, compile=True, matmul_precision="bfloat16"
        ).train

    warmup_s = {}
    # The fastest variant warms up first, so that its warm-up includes compilation.
    for name in [fastest, *(name for name in variants if name != fastest)]:
        run = variants[name]
        start = time.perf_counter()
        run(args.warmup)
        warmup_s[name] = time.perf_counter() - start

    rates: dict[str, list[float]] = {name: [] for name in variants}
    cpu_rates: dict[str, list[float]] = {name: [] for name in variants}
    rounds = max(1, math.ceil(args.steps / args.block))
    for _ in range(rounds):
        for name, run in variants.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            run(args.block)
            rates[name].append(args.block / (time.perf_counter() - start))
            cpu_rates[name].append(args.block / (time.process_time() - start_cpu))

    per_step = statistics.median(rates[bare]) ** -1
    print(
        f"threads={torch.get_num_threads()} batch={bs} obs_dim={args.obs_dim} "
        f"act_dim={args.act_dim} steps/variant={rounds * args.block} in {rounds} interleaved blocks"
    )
    print(
        f"{'variant':50s} {'steps/s':>7s} {'min':>5s} {'max':>5s} {'x (a)':>6s} "
        f"{'per CPU-s':>9s} {'x (a)':>6s} {'warm-up s':>9s}"
    )
    for name, rate in rates.items():
        ratio = statistics.median(r / b for r, b in zip(rate, rates[bare]))
        cpu_ratio = statistics.median(r / b for r, b in zip(cpu_rates[name], cpu_rates[bare]))
        print(
            f"{name:50s} {statistics.median(rate):7.0f} {min(rate):5.0f} {max(rate):5.0f} "
            f"{ratio:6.2f} {statistics.median(cpu_rates[name]):9.0f} {cpu_ratio:6.2f} "
            f"{warmup_s[name]:9.1f}"
        )
    compile_s = warmup_s[fastest] - args.warmup * per_step
    print(f"(b) compile time (its warm-up less {args.warmup} steps at (a)'s rate): {compile_s:.1f} s")
    if not args.skip_bf16:
        a16, b16 = "(a16) bare eager PyTorch, Adam, bf16 matmul", "(b16) BCTrainer compiled, bf16 matmul"
        ratio = statistics.median(r / b for r, b in zip(rates[b16], rates[a16]))
        print(f"(b16) / (a16), both computing float32 matmuls in bfloat16 (oneDNN): {ratio:.2f}")


if __name__ == "__main__":
    main()
