"""Evaluations in a worker process: the same results as in the run's process, and a safe fallback."""

import json
import time

import pytest
import torch
from hydra import compose, initialize
from omegaconf import OmegaConf
from torchrl.data import Bounded, Unbounded

from torchrl_il.config import register_configs
from torchrl_il.data.aggregation import STATE_FILE
from torchrl_il.evaluation import EvalResult, evaluate
from torchrl_il.evaluation.background import (
    BackgroundEvaluator,
    Evaluation,
    background_wanted,
    can_evaluate_in_background,
)
from torchrl_il.experiment import run
from torchrl_il.experts import make_expert
from torchrl_il.experts.imperfect import NoisyLabelExpert
from torchrl_il.envs import make_env
from torchrl_il.instantiate import ConfigError
from torchrl_il.io import atomic_torch_save
from torchrl_il.objectives import build_learner
from torchrl_il.policies import make_deterministic_policy, make_gaussian_policy

register_configs()
DAGGER = ["env=point_mass_easy", "algo=dagger", "algo.rounds=3", "algo.labels_per_round=100",
          "algo.episode_steps=50", "algo.steps_per_round=30", "eval.episodes=2", "logger=none",
          "train.progress=false", "policy=deterministic", "policy.num_cells=[32,32]", "env.num_envs=2"]


def _cfg(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=[*DAGGER, *overrides])


def _metrics(results: dict) -> dict:
    sample = {k: v for k, v in results.get("eval_sample", {}).items() if k != "eval_s"}
    return {"eval": results["eval"], "rounds": [r["eval"] for r in results["rounds"]], "sample": sample,
            "expert": results["expert"], "random": results["random"], "data": results["data"]}


def test_a_run_evaluated_in_a_worker_has_the_same_results(tmp_path):
    """The Gaussian head: its mode in the worker, its sampled final evaluation here, beside the worker."""
    gaussian = ("policy=gaussian", "policy.num_cells=[32,32]")
    here = run(_cfg("eval.background=never", *gaussian), tmp_path / "here")
    worker = run(_cfg("eval.background=always", *gaussian), tmp_path / "worker")
    assert not here["time"]["background_evaluation"] and worker["time"]["background_evaluation"]
    assert worker["eval_sample"]  # (a spawned worker may start after this short run took every job itself)
    assert _metrics(worker) == _metrics(here)


def test_a_round_committed_before_its_evaluation_is_evaluated_on_resume(tmp_path):
    """A run killed after committing a round whose evaluation the worker had not returned."""
    reference = run(_cfg("eval.background=never"), tmp_path / "reference")
    killed = tmp_path / "killed"
    run(_cfg("eval.background=never", "algo.rounds=2"), killed)
    (killed / "results.json").unlink()
    (killed / "status.json").unlink(missing_ok=True)
    state_path = killed / "interactive" / STATE_FILE
    state = torch.load(state_path, weights_only=True)
    state["records"][-1]["eval"] = None  # as committed while the worker was evaluating round 2
    atomic_torch_save(state, state_path)
    resumed = run(_cfg("eval.background=never"), killed)
    assert _metrics(resumed) == _metrics(reference)


def test_what_can_run_in_a_worker():
    spec = Bounded(-1, 1, shape=(1,))
    expert = make_expert("cartpole_swingup", action_spec=spec)
    deterministic = make_deterministic_policy(Unbounded(shape=(5,)), spec)
    gaussian = make_gaussian_policy(Unbounded(shape=(5,)), spec)
    assert can_evaluate_in_background(deterministic, expert)
    assert can_evaluate_in_background(gaussian, expert)  # its mode: a plain function of the observation
    assert not can_evaluate_in_background(gaussian, expert, interaction="random")  # draws from torch's generator
    assert not can_evaluate_in_background(deterministic, NoisyLabelExpert(expert, noise_std=0.1, seed=0))
    obstacle = make_expert("point_mass_obstacle", action_spec=Bounded(-1, 1, shape=(2,)))
    assert not can_evaluate_in_background(None, obstacle)  # its coins come from its own generator


def test_when_a_run_uses_a_worker():
    assert not background_wanted("never", multirun=False)
    assert background_wanted("always", multirun=True)
    assert not background_wanted("auto", multirun=True)  # the launcher fills the cores
    with pytest.raises(ValueError, match="auto, always, never"):
        background_wanted("sometimes", multirun=False)
    with pytest.raises(ConfigError, match="eval.background must be one of auto, always, never"):
        from torchrl_il.config import validate
        validate(_cfg("eval.background=sometimes"))


@pytest.fixture
def worker_setup():
    cfg = OmegaConf.create(OmegaConf.to_container(_cfg(), resolve=True))
    env = make_env("point_mass_easy")
    expert = make_expert("point_mass_easy", action_spec=env.action_spec)
    torch.manual_seed(0)
    policy, _ = build_learner(cfg, env.observation_spec["observation"], env.action_spec)  # as the run builds it

    def here(p, interaction="deterministic", episodes=2):
        return evaluate(p, "point_mass_easy", episodes=episodes, expert=expert, interaction=interaction)

    return cfg, policy, here


def test_jobs_the_worker_fails_or_has_not_started_are_evaluated_here(worker_setup):
    cfg, policy, here = worker_setup
    expected = here(policy)
    with BackgroundEvaluator(cfg, evaluate_here=here) as worker:
        first = worker.submit_learner(policy)
        while not first.ready():  # the worker is up (a spawned one imports for a few seconds)
            time.sleep(0.05)
        assert first.result() == expected and first.where == "worker"
        # The worker builds its learner from the config: 2x32 units, not this one's 2x256.
        other = make_deterministic_policy(Unbounded(shape=(4,)), Bounded(-1, 1, shape=(2,)))
        failed = worker.submit_learner(other)
        jobs = [worker.submit_learner(policy) for _ in range(4)]
        last = jobs[-1].result()  # the worker is still on the first ones: this process takes it
        assert jobs[-1].where == "here" and last == expected
        assert all(job.result() == expected for job in jobs)
        assert failed.result() == here(other) and failed.where == "here"


def test_a_worker_that_dies_leaves_its_jobs_to_the_run(worker_setup):
    cfg, policy, here = worker_setup
    expected = here(policy)
    with BackgroundEvaluator(cfg, evaluate_here=here) as worker:
        assert worker.submit_learner(policy).result() == expected
        worker._process.kill()
        worker._process.join()
        jobs = [worker.submit_learner(policy) for _ in range(2)]
        assert [job.result() for job in jobs] == [expected, expected]
        assert not worker.alive
        later = worker.submit_learner(policy)
        assert later.where == "here" and later.result() == expected


def test_a_done_evaluation_returns_its_result():
    result = EvalResult(return_mean=1.0, return_std=0.0, episodes=1, returns=[1.0])
    job = Evaluation.done(result)
    assert job.ready() and job.result() is result


def test_results_json_records_where_the_evaluations_ran(tmp_path):
    results = run(_cfg("eval.background=never", "algo=bc", "algo.rounds=1"), tmp_path)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["time"]["background_evaluation"] is False and results["eval"] == on_disk["eval"]
