"""The reference evaluations are cached on disk: reused, keyed by what they depend on, never trusted blindly."""

import json
import logging

import pytest
from hydra import compose, initialize

from torchrl_il import experiment
from torchrl_il.config import register_configs
from torchrl_il.evaluation import EvalResult, ReferenceCache
from torchrl_il.experiment import reference_key, run

register_configs()
BC = ["env=point_mass_easy", "algo=bc", "data.num_demos=1", "train.steps=20", "eval.episodes=2",
      "eval.sample=false", "logger=none", "train.progress=false", "policy.num_cells=[16]", "env.num_envs=2",
      # In the run's process, where the counter of random policies built sees them.
      "eval.background=never"]


def _metrics(out) -> dict:
    results = json.loads((out / "results.json").read_text())
    return {k: results[k] for k in ("eval", "expert", "random")}


def _run(out, *overrides):
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[*BC, *overrides])
    run(cfg, out)
    return _metrics(out)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv("TORCHRL_IL_CACHE", str(folder))
    return folder / "references"


@pytest.fixture
def random_policies(monkeypatch):
    """Counts the uniform random policies built: one per reference evaluation computed."""
    built = []
    original = experiment.UniformRandomPolicy

    def counted(*args, **kwargs):
        built.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(experiment, "UniformRandomPolicy", counted)
    return built


def test_a_second_run_reuses_the_references_with_identical_metrics(tmp_path, cache, random_policies):
    first = _run(tmp_path / "a")
    assert len(random_policies) == 1 and len(list(cache.glob("*.json"))) == 2
    second = _run(tmp_path / "b")
    assert len(random_policies) == 1  # nothing recomputed
    assert second == first


def test_a_changed_expert_setting_misses_the_cache(tmp_path, cache, random_policies):
    _run(tmp_path / "a", "expert=noisy", "expert.noise_std=0.1")
    _run(tmp_path / "b", "expert=noisy", "expert.noise_std=0.3")
    # The expert's entry misses; the random policy's, which no expert setting changes, is reused.
    assert len(random_policies) == 1 and len(list(cache.glob("*.json"))) == 3
    with initialize(version_base=None, config_path="../../conf"):
        a = compose("config", overrides=[*BC, "expert=noisy", "expert.noise_std=0.1"])
        b = compose("config", overrides=[*BC, "expert=noisy", "expert.noise_std=0.3"])
        c = compose("config", overrides=[*BC, "expert=noisy", "expert.noise_std=0.1", "eval.episodes=3"])
    assert len({ReferenceCache.digest(reference_key(cfg, "expert")) for cfg in (a, b, c)}) == 3


@pytest.mark.parametrize("damage", ["truncated", "other key", "wrong count", "not json"])
def test_a_corrupted_entry_is_refused_in_one_line_and_recomputed(tmp_path, cache, random_policies, caplog, damage):
    first = _run(tmp_path / "a")
    entry = next(p for p in cache.glob("*.json") if json.loads(p.read_text())["key"]["policy"] == "random")
    text = entry.read_text()
    record = json.loads(text)
    if damage == "truncated":
        entry.write_text(text[: len(text) // 2])
    elif damage == "other key":
        record["key"]["task"] = "cartpole_swingup"
        entry.write_text(json.dumps(record))
    elif damage == "wrong count":
        record["result"]["returns"] = record["result"]["returns"][:1]
        entry.write_text(json.dumps(record))
    else:
        entry.write_bytes(b"\xff\xfe garbage")
    with caplog.at_level(logging.WARNING, logger="torchrl_il.evaluation.reference"):
        second = _run(tmp_path / "b")
    refused = [r for r in caplog.records if "refused" in r.getMessage()]
    assert len(refused) == 1 and "\n" not in refused[0].getMessage() and str(entry) in refused[0].getMessage()
    assert len(random_policies) == 2  # recomputed
    assert second == first
    assert json.loads(entry.read_text()) == json.loads(text)  # and stored again, as it was


def test_caching_off_computes_every_time(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHRL_IL_CACHE", "off")
    cache = ReferenceCache.default()
    calls = []

    def compute():
        calls.append(1)
        return EvalResult(return_mean=1.0, return_std=0.0, episodes=1, returns=[1.0])

    cache.evaluate({"policy": "expert"}, compute)
    cache.evaluate({"policy": "expert"}, compute)
    assert cache.root is None and len(calls) == 2
