"""The same command twice gives the same ``results.json`` metrics, at 1 and at 2 threads."""

import json

import pytest
import torch
from hydra import compose, initialize

from torchrl_il.config import register_configs
from torchrl_il.experiment import run

register_configs()
DAGGER = ["env=point_mass_easy", "algo=dagger", "algo.rounds=2", "algo.labels_per_round=100",
          "algo.episode_steps=50", "algo.steps_per_round=30", "eval.episodes=1", "eval.sample=false",
          "logger=none",
          "train.progress=false", "policy.num_cells=[32,32]", "env.num_envs=2"]


def _metrics(tree):
    """``results.json`` without what is not a result: timings and the run's own config."""
    if isinstance(tree, dict):
        return {k: _metrics(v) for k, v in tree.items()
                if k not in ("time", "config") and not k.endswith("_s")}
    if isinstance(tree, list):
        return [_metrics(v) for v in tree]
    return tree


def _dagger(out, threads: int) -> dict:
    with initialize(version_base=None, config_path="../conf"):
        cfg = compose("config", overrides=[*DAGGER, f"train.threads={threads}"])
    previous = torch.get_num_threads()
    try:
        run(cfg, out)
    finally:
        torch.set_num_threads(previous)
    return _metrics(json.loads((out / "results.json").read_text()))


@pytest.mark.slow
def test_dagger_is_deterministic_at_one_and_two_threads(tmp_path):
    one = [_dagger(tmp_path / f"t1_{i}", 1) for i in range(2)]
    two = [_dagger(tmp_path / f"t2_{i}", 2) for i in range(2)]
    assert one[0] == one[1]
    assert two[0] == two[1]
    assert one[0]["rounds"][-1]["eval"]["return_mean"] is not None
    # Identical across thread counts too: every reduction here is small enough for one thread's order.
    assert one[0] == two[0]
