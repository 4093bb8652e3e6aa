"""SAC updates per second: TorchRL's eager ``SACLoss`` loop, the compiled step, and bare PyTorch.

All three train the same networks (2x256 ReLU actor to a tanh-squashed Gaussian, two
2x256 ReLU critics, a learned temperature, Polyak-averaged target critics, Adam at
3e-4) on batches of 256 drawn uniformly from the same 100k transitions of
cartpole_swingup's shapes (5 observations, 1 action):

- (a) ``SoftActorCritic(compile=False)``: one update is the replay sample, TorchRL's
  ``SACLoss`` forward, ``backward``, ``torch.optim.Adam.step`` and ``SoftUpdate``, the
  loop the trainer ran before the compiled step;
- (b) ``SoftActorCritic(compile=True)``: the same sample, then the whole
  update as one ``torch.compile`` graph (:class:`torchrl_il.trainers.sac_step.CompiledSACStep`);
- (c) a bare eager PyTorch SAC update written out here, with ``torch.optim.Adam``.

Variants run interleaved, in blocks, so that load from other processes hits all of
them alike; the table reports the median rate over blocks and the ratio to (a)
(median of the per-block ratios). Warm-up updates, compilation included, are not
timed; their time is reported.

Usage:
    python benchmarks/bench_sac.py --updates 1500 --threads 1
"""

from __future__ import annotations

import argparse
import logging
import math
import statistics
import tempfile
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torch import nn
from torch.nn import functional as F

from torchrl_il.io import write_benchmark_section
from torchrl_il.loggers import MetricLogger
from torchrl_il.trainers import SACSettings, SoftActorCritic

TASK, OBS_DIM, ACT_DIM = "cartpole_swingup", 5, 1
DATASET_SIZE = 100_000
GAMMA, TAU, LR, ALPHA_INIT = 0.99, 0.005, 3e-4, 0.1
# biased_softplus_1.0: softplus(x + bias) + min_val equals 1 at x = 0 (TorchRL's NormalParamExtractor).
SCALE_MIN = 0.01
SCALE_BIAS = math.log(math.expm1(1.0 - SCALE_MIN))


def make_transitions(n: int, seed: int = 0) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    done = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({
        "observation": torch.randn(n, OBS_DIM, generator=gen),
        "action": torch.rand(n, ACT_DIM, generator=gen) * 2 - 1,
        "next": {"observation": torch.randn(n, OBS_DIM, generator=gen), "reward": torch.randn(n, 1, generator=gen),
                 "done": done, "terminated": done.clone(), "truncated": done.clone()},
    }, [n])


def trainer_loop(data: TensorDict, batch_size: int, *, compile: bool) -> Callable[[int], None]:
    """``SoftActorCritic``'s own update, on a buffer filled with ``data``."""
    settings = SACSettings(batch_size=batch_size, buffer_size=data.shape[0], progress=False, compile=compile,
                           lr=LR, gamma=GAMMA, tau=TAU, alpha_init=ALPHA_INIT)
    trainer = SoftActorCritic(TASK, settings, tempfile.mkdtemp(), MetricLogger(None))
    trainer.buffer.extend(data)
    if compile and trainer.compiled_step is None:
        raise SystemExit("the compiled SAC step does not cover this agent")

    def run(updates: int) -> None:
        for _ in range(updates):
            trainer._update()

    return run


def mlp(inputs: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, outputs))


def bare_loop(data: TensorDict, batch_size: int) -> Callable[[int], None]:
    """The same update written directly in eager PyTorch."""
    obs, act = data["observation"], data["action"]
    next_obs, reward = data["next", "observation"], data["next", "reward"]
    not_terminated = (~data["next", "terminated"]).float()
    actor = mlp(OBS_DIM, 2 * ACT_DIM)
    critics = nn.ModuleList([mlp(OBS_DIM + ACT_DIM, 1) for _ in range(2)])
    targets = nn.ModuleList([mlp(OBS_DIM + ACT_DIM, 1) for _ in range(2)])
    targets.load_state_dict(critics.state_dict())
    log_alpha = torch.tensor(math.log(ALPHA_INIT), requires_grad=True)
    optimizer = torch.optim.Adam([*actor.parameters(), *critics.parameters(), log_alpha], lr=LR)
    target_entropy = -float(ACT_DIM)

    def policy(observation):
        loc, raw_scale = actor(observation).chunk(2, -1)
        scale = F.softplus(raw_scale + SCALE_BIAS) + SCALE_MIN
        pre_tanh = loc + scale * torch.randn_like(loc)
        log_prob = (-0.5 * ((pre_tanh - loc) / scale) ** 2 - scale.log() - 0.5 * math.log(2 * math.pi)
                    - 2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))).sum(-1, keepdim=True)
        return torch.tanh(pre_tanh), log_prob

    def q_values(nets, observation, action):
        x = torch.cat([observation, action], -1)
        return torch.stack([net(x) for net in nets])

    def run(updates: int) -> None:
        for _ in range(updates):
            idx = torch.randint(obs.shape[0], (batch_size,))
            o, a, o2, r, live = obs[idx], act[idx], next_obs[idx], reward[idx], not_terminated[idx]
            alpha = log_alpha.detach().exp()
            with torch.no_grad():
                a2, logp2 = policy(o2)
                next_value = (q_values(targets, o2, a2) - alpha * logp2).min(0)[0]
                target = r + GAMMA * live * next_value
            loss_q = ((q_values(critics, o, a) - target) ** 2).sum(0).mean()
            new_a, logp = policy(o)
            for p in critics.parameters():
                p.requires_grad_(False)
            loss_actor = (alpha * logp - q_values(critics, o, new_a).min(0)[0]).mean()
            for p in critics.parameters():
                p.requires_grad_(True)
            loss_alpha = (-log_alpha * (logp.detach() + target_entropy)).mean()
            optimizer.zero_grad(set_to_none=True)
            (loss_q + loss_actor + loss_alpha).backward()
            optimizer.step()
            with torch.no_grad():
                torch._foreach_lerp_(list(targets.parameters()), list(critics.parameters()), TAU)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=1500, help="timed updates per variant")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--block", type=int, default=100, help="updates per timed block")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--doc", default=None, help="also write the output as a section of this page")
    args = parser.parse_args()
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # quiet: no storage-initialised lines
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = make_transitions(DATASET_SIZE)
    bs = args.batch_size

    eager = "(a) SoftActorCritic eager: SACLoss + Adam + SoftUpdate"
    compiled = "(b) SoftActorCritic compiled"
    bare = "(c) bare eager PyTorch SAC, Adam"
    variants = {eager: trainer_loop(data, bs, compile=False), compiled: trainer_loop(data, bs, compile=True),
                bare: bare_loop(data, bs)}
    warmup_s = {}
    for name, run in variants.items():
        start = time.perf_counter()
        run(args.warmup)
        warmup_s[name] = time.perf_counter() - start

    rates: dict[str, list[float]] = {name: [] for name in variants}
    rounds = max(1, math.ceil(args.updates / args.block))
    for _ in range(rounds):
        for name, run in variants.items():
            start = time.perf_counter()
            run(args.block)
            rates[name].append(args.block / (time.perf_counter() - start))

    lines = [f"threads={torch.get_num_threads()} batch={bs} obs_dim={OBS_DIM} act_dim={ACT_DIM} "
             f"updates/variant={rounds * args.block} in {rounds} interleaved blocks",
             f"{'variant':56s} {'updates/s':>9s} {'min':>6s} {'max':>6s} {'x (a)':>6s} {'warm-up s':>9s}"]
    for name, rate in rates.items():
        ratio = statistics.median(r / e for r, e in zip(rate, rates[eager]))
        lines.append(f"{name:56s} {statistics.median(rate):9.1f} {min(rate):6.1f} {max(rate):6.1f} "
                     f"{ratio:6.2f} {warmup_s[name]:9.1f}")
    print("\n".join(lines))
    if args.doc:
        command = (f"python benchmarks/bench_sac.py --updates {args.updates} --batch-size {bs} --block {args.block} "
                   f"--warmup {args.warmup}" + (f" --threads {args.threads}" if args.threads is not None else "")
                   + f" --doc {args.doc}")
        write_benchmark_section(args.doc, "sac-updates", "SAC updates per second", command, lines)

if __name__ == "__main__":
    main()
