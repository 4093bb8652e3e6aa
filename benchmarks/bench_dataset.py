"""What the dataset checksum costs: save and load of a 1M-transition dataset with and without it.

A dataset of ``transitions`` transitions with the entries a collected dataset has
(observation 17, action and expert action 6, next observation, reward, done flags,
step counts, episode ids) is written as format-2 tensor files into a temporary
folder and read back, once with the XXH3-128 checksum of every file and once
without. Each measurement is repeated and the best time kept, as the machine may be
shared; the page cache is warm for the reads (the files were just written), so the
figures are the CPU cost of the format, not the disk's speed.

Usage:
    python benchmarks/bench_dataset.py --transitions 1000000
"""

import argparse
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.data.tensor_files import _checksum, read_tensor_table, write_tensor_table


def make_transitions(n: int, obs_dim: int = 17, action_dim: int = 6) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    steps = 1000
    return TensorDict({
        keys.OBSERVATION: torch.randn(n, obs_dim, generator=g),
        keys.ACTION: torch.rand(n, action_dim, generator=g) * 2 - 1,
        keys.EXPERT_ACTION: torch.rand(n, action_dim, generator=g) * 2 - 1,
        keys.EPISODE: torch.arange(n) // steps,
        keys.IS_INIT: (torch.arange(n) % steps == 0).unsqueeze(-1),
        keys.NEXT: TensorDict({
            keys.OBSERVATION: torch.randn(n, obs_dim, generator=g),
            keys.REWARD: torch.rand(n, 1, generator=g),
            keys.DONE: (torch.arange(n) % steps == steps - 1).unsqueeze(-1),
            keys.TERMINATED: torch.zeros(n, 1, dtype=torch.bool),
            keys.TRUNCATED: (torch.arange(n) % steps == steps - 1).unsqueeze(-1),
            keys.STEP_COUNT: (torch.arange(n) % steps + 1).unsqueeze(-1),
            keys.EPISODE_REWARD: torch.rand(n, 1, generator=g),
        }, [n]),
    }, [n])


def best_of(repeats: int, fn) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    data = make_transitions(args.transitions)
    size = sum(t.numel() * t.element_size() for t in data.values(True, True))
    rows = []
    with tempfile.TemporaryDirectory() as root:
        for checksum in (False, True):
            folder = Path(root) / f"checksum_{checksum}"
            tables = []
            save_s = best_of(args.repeats, lambda: tables.append(write_tensor_table(data, folder, checksum=checksum)))
            table = tables[-1]
            load_s = best_of(args.repeats, lambda: read_tensor_table(folder, table, length=args.transitions,
                                                                     where="benchmark"))
            rows.append((checksum, save_s, load_s))
        loaded = read_tensor_table(folder, table, length=args.transitions, where="benchmark")
        assert (loaded == data).all()
    print(f"{args.transitions} transitions, {size / 2**20:.0f} MiB in {len(table)} tensor files, "
          f"{torch.get_num_threads()} torch threads, best of {args.repeats}")
    print(f"{'':18}{'save (s)':>10}{'load (s)':>10}")
    for checksum, save_s, load_s in rows:
        print(f"{'with checksum' if checksum else 'without checksum':18}{save_s:>10.3f}{load_s:>10.3f}")
    (_, save0, load0), (_, save1, load1) = rows
    print(f"{'checksum cost':18}{save1 - save0:>+10.3f}{load1 - load0:>+10.3f}")
    hash_s = best_of(args.repeats, lambda: [_checksum(t.contiguous()) for t in data.values(True, True)])
    print(f"XXH3-128 alone over the {size / 2**20:.0f} MiB: {hash_s:.3f} s ({size / 2**30 / hash_s:.1f} GiB/s)")


if __name__ == "__main__":
    main()
