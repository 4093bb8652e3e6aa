"""The interactive algorithms: round bookkeeping, aggregation, resume after a kill, contracts."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize

from torchrl_il import keys
from torchrl_il.config import register_configs
from torchrl_il.data import RoundStore
from torchrl_il.data.sources import CORRECTIVE, DEMONSTRATION, ROLLOUT, TAKEOVER
from torchrl_il.experiment import run
from torchrl_il.experts import make_expert
from torchrl_il.envs import make_env
from torchrl_il.policies import CHUNK_HEADS, POLICIES
from torchrl_il.runs import IDENTITY_FILE, RunIdentityError
from tests.collectors.test_rollouts import assert_same_transitions

register_configs()
ROOT = Path(__file__).resolve().parents[2]

# A small budget: 3 rounds of 2 episodes of 50 steps, 30 gradient steps each.
SMALL = ["algo.rounds=3", "algo.labels_per_round=100", "algo.episode_steps=50", "algo.steps_per_round=30",
         "eval.episodes=2", "logger=none", "train.progress=false", "policy.num_cells=[32,32]", "env.num_envs=4"]


def _cfg(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=[*SMALL, *overrides])


def _dataset(run_dir: Path, rounds: int):
    return RoundStore(run_dir / "interactive").aggregate(rounds)


@pytest.mark.parametrize("algo", ["bc", "dagger", "dart", "bc_corrective"])
def test_round_counts_add_up(tmp_path, algo):
    res = run(_cfg("env=reacher_easy", f"algo={algo}"), tmp_path)
    rounds = res["rounds"]
    assert [r["round"] for r in rounds] == [0, 1, 2]
    per_round = [r["data"]["round_labels"] for r in rounds]
    assert per_round == [100, 100, 100]
    assert [r["data"]["expert_labels"] for r in rounds] == [100, 200, 300]
    assert res["data"]["expert_labels"] == 300 == res["data"]["transitions"]
    assert [r["gradient_steps"] for r in rounds] == [30, 60, 90]
    data = _dataset(tmp_path, 3)
    assert data.shape[0] == 300
    assert torch.bincount(data.get(keys.ROUND)).tolist() == [100, 100, 100]
    # Episode ids are unique across rounds: every round's episodes get new ids.
    ids_per_round = [set(data.get(keys.EPISODE)[data.get(keys.ROUND) == r].tolist()) for r in range(3)]
    assert all(a.isdisjoint(b) for i, a in enumerate(ids_per_round) for b in ids_per_round[i + 1:])
    sources = data.get(keys.SOURCE)
    expected = {"bc": {DEMONSTRATION}, "dart": {DEMONSTRATION}, "dagger": {DEMONSTRATION, ROLLOUT},
                "bc_corrective": {DEMONSTRATION, CORRECTIVE}}[algo]
    assert set(sources.unique().tolist()) == expected
    if algo == "dagger":
        # first_round schedule: the expert alone in round 0, the learner after.
        assert [r["beta"] for r in rounds] == [1.0, 0.0, 0.0]
        assert bool((sources[data.get(keys.ROUND) > 0] == ROLLOUT).all())
    assert (tmp_path / "results.json").is_file()


def test_labels_are_clean_expert_actions(tmp_path):
    """DART's stored labels carry no noise; DAgger's are the expert's on the visited states."""
    for algo in ("dart", "dagger"):
        out = tmp_path / algo
        extra = ["algo.noise_std=0.5"] if algo == "dart" else []
        run(_cfg("env=cartpole_swingup", f"algo={algo}", *extra), out)
        data = _dataset(out, 3)
        expert = make_expert("cartpole_swingup", action_spec=make_env("cartpole_swingup").action_spec)
        labels = expert(data.select(keys.OBSERVATION).clone()).get(keys.EXPERT_ACTION)
        assert torch.equal(data.get(keys.EXPERT_ACTION), labels)
        if algo == "dart":
            # The executed actions were noisy.
            assert (data.get(keys.ACTION) - data.get(keys.EXPERT_ACTION)).abs().mean() > 0.05


def test_dart_fits_noise_to_the_learner_error(tmp_path):
    res = run(_cfg("env=reacher_easy", "algo=dart", "algo.noise_std=0.3"), tmp_path)
    noise = [r["noise_std"] for r in res["rounds"]]
    assert noise[0] == pytest.approx(0.3)  # the half range of reacher's actions is 1
    assert noise[1] != pytest.approx(0.3) and noise[1] > 0
    # The error is measured on one held-out episode (50 steps) after rounds 0 and 1, queried
    # but never stored; the last round measures nothing.
    totals = res["data"]
    assert totals["expert_labels"] == _dataset(tmp_path, 3).shape[0] == 300
    assert totals["expert_queries"] == totals["env_steps"] == 300 + 2 * 50
    fixed = run(_cfg("env=reacher_easy", "algo=dart", "algo.noise_std=0.3", "algo.noise_fit=fixed"),
                tmp_path / "fixed")
    assert [r["noise_std"] for r in fixed["rounds"]] == pytest.approx([0.3] * 3)
    assert fixed["data"]["expert_queries"] == 300


def test_dart_noise_comes_from_episodes_the_learner_was_not_trained_on(tmp_path):
    from torchrl_il.collectors import NoisyExpertRollouts, RoundContext
    from torchrl_il.collectors.rounds import HELD_OUT_SEED

    env = make_env("reacher_easy")
    expert = make_expert("reacher_easy", action_spec=env.action_spec)
    perfect = make_expert("reacher_easy", action_spec=env.action_spec, action_key=keys.ACTION)
    context = RoundContext(index=0, seed=100, task="reacher_easy", expert=expert, learner=perfect,
                           action_spec=env.action_spec, labels=100, episode_steps=50, episodes=2, num_envs=2)
    strategy = NoisyExpertRollouts(torch.tensor([0.3, 0.3]), held_out=2)
    data = strategy.collect(context)
    before = (data.expert_queries, data.env_steps)
    strategy.after_training(context, data)
    # A learner that is the expert makes no error: the next noise is zero; two held-out
    # episodes of 50 steps were queried.
    assert torch.equal(strategy.noise_std, torch.zeros(2))
    assert (data.expert_queries, data.env_steps) == (before[0] + 100, before[1] + 100)
    held = context.held_out(context.mixture(beta=1.0), 2)
    assert not bool((held.get(keys.OBSERVATION)[:1] == data.transitions.get(keys.OBSERVATION)[:1]).all())
    assert HELD_OUT_SEED > 2 * context.episodes


@pytest.mark.parametrize("algo", ["hg_dagger", "hg_dagger_ensemble"])
def test_gated_dagger_labels_only_takeovers(tmp_path, algo):
    res = run(_cfg("env=reacher_easy", f"algo={algo}", "algo.ensemble_size=2", "algo.max_steps_factor=2"), tmp_path)
    data = _dataset(tmp_path, 3)
    later = data[data.get(keys.ROUND) > 0]
    assert bool((later.get(keys.SOURCE) == TAKEOVER).all())
    assert bool(later.get(keys.EXPERT_ACTED).all())
    for record in res["rounds"][1:]:
        d = record["data"]
        assert d["round_labels"] >= 100 or d["env_steps"] - res["rounds"][0]["data"]["env_steps"] >= 200
    totals = res["data"]
    assert totals["expert_labels"] == data.shape[0]
    steps_after_round0 = totals["env_steps"] - 100
    labels_after_round0 = totals["expert_labels"] - 100
    if algo == "hg_dagger":
        # The expert judges every step.
        assert totals["expert_queries"] == totals["env_steps"]
    else:
        # The expert is asked only where it takes over.
        assert totals["expert_queries"] == totals["expert_labels"]
    assert labels_after_round0 <= steps_after_round0
    assert 0 < totals["takeovers"] <= labels_after_round0


def test_ensemble_dagger_labels_every_step_and_gates_on_spread_or_discrepancy(tmp_path):
    res = run(_cfg("env=reacher_easy", "algo=ensemble_dagger", "algo.ensemble_size=2"), tmp_path)
    data = _dataset(tmp_path, 3)
    later = data[data.get(keys.ROUND) > 0]
    assert bool((later.get(keys.SOURCE) == ROLLOUT).all())
    totals = res["data"]
    # Every visited state labelled, the expert asked at every step (the gate reads its action).
    assert totals["expert_labels"] == totals["expert_queries"] == totals["env_steps"] == data.shape[0] == 300
    fractions = [r["expert_acted_fraction"] for r in res["rounds"][1:]]
    assert all(0 <= f <= 1 for f in fractions)
    # Who acted is the gate's rule on the stored learner and expert actions, where the
    # learner would otherwise have acted (the spread is not stored: check the discrepancy).
    spec = make_env("reacher_easy").action_spec
    low, high = spec.space.low, spec.space.high
    gap = ((later.get(keys.LEARNER_ACTION) - later.get(keys.EXPERT_ACTION)).abs() / (high - low)).amax(-1)
    acted = later.get(keys.EXPERT_ACTED).squeeze(-1)
    assert bool(acted[gap > 0.1].all())


@pytest.mark.parametrize("policy", sorted(POLICIES))
def test_one_round_dagger_contract(tmp_path, policy):
    _one_round_dagger(tmp_path, policy)


@pytest.mark.parametrize("rule", ["policy.execute=2", "policy.temporal_ensemble=0.2"])
@pytest.mark.parametrize("policy", CHUNK_HEADS)
def test_one_round_dagger_contract_with_action_chunks(tmp_path, policy, rule):
    res = _one_round_dagger(tmp_path, policy, "policy.chunk=4", rule)
    assert res["config"]["policy"]["chunk"] == 4
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["policy"]
    assert all(name.startswith("head.") for name in state)  # the ActionChunkPolicy's head was trained


def test_dagger_with_chunks_reports_labelled_states_and_expert_actions(tmp_path):
    """The learner's rounds label each visited state with the expert's own chunk: k actions each,
    fewer at an episode's end; the expert's round holds its chunks already."""
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[
            "algo=dagger", "policy=deterministic", "policy.chunk=4", "env=cartpole_swingup", "algo.rounds=2",
            "algo.labels_per_round=200", "algo.steps_per_round=20", "eval.episodes=2", "eval.round_episodes=2",
            "logger=none", "train.progress=false"])
    run(cfg, tmp_path)
    saved = json.loads((tmp_path / "results.json").read_text())
    # One episode of 200 steps per round; the last three states of the learner's are padded 1, 2, 3 steps.
    assert saved["data"]["labelled_states"] == saved["data"]["expert_labels"] == 400
    assert saved["data"]["expert_actions"] == saved["data"]["expert_queries"] == 200 + 200 * 4 - 6
    assert [r["data"]["expert_actions"] for r in saved["rounds"]] == [200, 200 + 200 * 4 - 6]
    data = _dataset(tmp_path, 2)
    assert data.get(keys.EXPERT_ACTION_CHUNK).shape == (400, 4, 1)
    assert int(data.get(keys.CHUNK_IS_PAD).sum()) == 2 * 6


def test_unchunked_dagger_reports_no_chunk_counts(tmp_path):
    res = run(_cfg("env=point_mass_easy", "algo=dagger", "algo.rounds=2"), tmp_path)
    assert "expert_actions" not in res["data"] and "labelled_states" not in res["data"]
    assert all("expert_actions" not in r["data"] for r in res["rounds"])
    assert keys.EXPERT_ACTION_CHUNK not in _dataset(tmp_path, 2).keys()


def _one_round_dagger(tmp_path, policy, *overrides):
    res = run(_cfg("env=point_mass_easy", "algo=dagger", f"policy={policy}", "algo.rounds=1", *overrides), tmp_path)
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["algo"] == "dagger" and saved["policy"] == policy
    assert len(saved["rounds"]) == 1
    record = saved["rounds"][0]
    assert set(record["eval"]) >= {"return_mean", "normalized_return", "disagreement_rate"}
    assert record["data"]["expert_labels"] == saved["data"]["expert_labels"] == 100
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=True)["step"] == 30
    saved_policy = torch.load(tmp_path / "interactive" / "policies" / "round_000.pt", weights_only=True)
    final_policy = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["policy"]
    assert saved_policy.keys() == final_policy.keys()
    assert all(torch.equal(saved_policy[k], final_policy[k]) for k in saved_policy)
    assert res["eval"] == saved["eval"]
    return saved


def _train(run_dir: Path, *args):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), *SMALL, "env=reacher_easy", "algo=dagger",
           "algo.rounds=4", "algo.steps_per_round=200", f"hydra.run.dir={run_dir}", *args]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_resume_after_sigkill_gives_the_same_dataset(tmp_path):
    full, killed = tmp_path / "full", tmp_path / "killed"
    reference = _train(full)
    victim = _train(killed)
    state = killed / "interactive" / "state.pt"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and victim.poll() is None:
        if state.is_file() and torch.load(state, weights_only=True)["round"] >= 2:
            break
        time.sleep(0.05)
    assert victim.poll() is None, "the run ended before it could be killed"
    time.sleep(0.3)  # into round 3
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    assert not (killed / "results.json").exists()
    finished_before = torch.load(state, weights_only=True)["round"]
    assert 2 <= finished_before < 4
    resumed = _train(killed)
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read()[-2000:]
    assert reference.wait(timeout=300) == 0, reference.stderr.read()[-2000:]
    a, b = _dataset(full, 4), _dataset(killed, 4)
    assert a.shape == b.shape == (400,)
    for key in (keys.OBSERVATION, keys.EXPERT_ACTION, keys.ACTION, keys.ROUND, keys.EPISODE, keys.SOURCE):
        assert torch.equal(a.get(key), b.get(key)), key
    ra = json.loads((full / "results.json").read_text())
    rb = json.loads((killed / "results.json").read_text())
    assert ra["data"] == rb["data"]
    assert [r["eval"]["return_mean"] for r in ra["rounds"]] == [r["eval"]["return_mean"] for r in rb["rounds"]]


def test_expert_labels_are_the_x_axis_of_the_eval_charts(tmp_path):
    from torchrl_il.loggers import read_wandb_run

    res = run(_cfg("env=point_mass_easy", "algo=dagger", "logger=wandb"), tmp_path)
    rows = read_wandb_run(tmp_path)
    evals = [r for r in rows if "eval/normalized_return" in r]
    assert [r["eval/step"] for r in evals] == [100, 200, 300]
    assert [r["eval/normalized_return"] for r in evals] == pytest.approx(
        [r["eval"]["normalized_return"] for r in res["rounds"]])
    data_rows = [r for r in rows if "data/expert_labels" in r]
    assert [r["data/expert_labels"] for r in data_rows] == [100, 200, 300]


def test_from_scratch_rounds(tmp_path):
    res = run(_cfg("env=point_mass_easy", "algo=dagger", "algo.warm_start=false"), tmp_path)
    # Each round trains a fresh learner for steps_per_round on everything so far.
    assert [r["gradient_steps"] for r in res["rounds"]] == [30, 30, 30]
    assert res["data"]["transitions"] == 300


def test_a_round_that_labels_nothing(tmp_path):
    """A gate that never fires gives a round without labels; the run goes on and resumes."""
    res = run(_cfg("env=point_mass_easy", "algo=hg_dagger", "algo.threshold=1.0", "algo.max_steps_factor=1"),
              tmp_path)
    assert [r["data"]["round_labels"] for r in res["rounds"]] == [100, 0, 0]
    assert res["data"]["expert_labels"] == 100 == res["data"]["transitions"]
    assert res["data"]["expert_queries"] == res["data"]["env_steps"]  # the expert watched every step
    store = RoundStore(tmp_path / "interactive")
    assert store.aggregate(3).shape == (100,)


@pytest.mark.slow
def test_a_resume_under_another_identity_or_with_fewer_rounds_is_refused(tmp_path):
    run(_cfg("env=point_mass_easy", "algo=dagger", "algo.rounds=2"), tmp_path)
    identity = json.loads((tmp_path / IDENTITY_FILE).read_text())
    assert identity["task"] == "point_mass_easy" and identity["seed"] == 0
    assert identity["algo"]["name"] == "dagger" and identity["algo"]["labels_per_round"] == 100
    assert "rounds" not in identity["algo"]
    state = (tmp_path / "interactive" / "state.pt").read_bytes()
    with pytest.raises(ValueError) as err:
        run(_cfg("env=point_mass_easy", "algo=dagger", "algo.rounds=1"), tmp_path)
    assert str(err.value) == (
        f"run folder {tmp_path} already holds 2 finished rounds and algo.rounds=1 asks for fewer; "
        "pass algo.rounds=2 or more, or use another run folder")
    (tmp_path / "results.json").unlink()  # as if killed after its last round
    with pytest.raises(RunIdentityError) as err:
        run(_cfg("env=reacher_easy", "algo=dagger", "algo.rounds=3", "seed=3"), tmp_path)
    assert str(err.value) == (
        f"run folder {tmp_path} holds the saved rounds of another run: "
        "task ('point_mass_easy' saved, 'reacher_easy' now); backbone.angles ('raw' saved, 'sincos' now); "
        "seed (0 saved, 3 now)")
    with pytest.raises(RunIdentityError, match=r"algo.labels_per_round \(100 saved, 50 now\)$"):
        run(_cfg("env=point_mass_easy", "algo=dagger", "algo.rounds=3", "algo.labels_per_round=50"), tmp_path)
    assert (tmp_path / "interactive" / "state.pt").read_bytes() == state
    assert json.loads((tmp_path / IDENTITY_FILE).read_text()) == identity
    # The run itself resumes, with more rounds.
    res = run(_cfg("env=point_mass_easy", "algo=dagger", "algo.rounds=3"), tmp_path)
    assert [r["round"] for r in res["rounds"]] == [0, 1, 2]


def _canonical(data):
    """The aggregated transitions in one order: by round, episode and step."""
    order = (data.get(keys.ROUND) * 1_000_000 + data.get(keys.EPISODE) * 1_000
             + data.get(keys.STEP_COUNT).reshape(-1))
    return data[torch.argsort(order)]


@pytest.mark.slow
def test_dagger_mixture_collected_by_workers_gives_the_single_process_dataset(tmp_path):
    """beta 0.5 every round, 3 episodes per round on 2 environments (one runs two back to back):
    2 MultiSyncCollector workers and 2 mp-launched DistributedCollector workers aggregate what
    one process does (exactly in episodes, steps, coins and sources; values up to the
    rounding of the learner's matrix products, which BLAS picks by the number of rows)."""
    mixed = ["env=cartpole_swingup", "algo=dagger", "algo/beta_schedule=constant", "algo.beta_schedule.beta=0.5",
             "algo.rounds=2", "algo.labels_per_round=150", "env.num_envs=2", "algo.steps_per_round=20"]
    run(_cfg(*mixed), tmp_path / "alone")
    alone = _canonical(_dataset(tmp_path / "alone", 2))
    assert alone.shape == (300,)
    fraction = alone.get(keys.EXPERT_ACTED).float().mean().item()
    assert 0.3 < fraction < 0.7
    run(_cfg(*mixed, "algo.workers=2", "algo.collector=multi_sync"), tmp_path / "multi_sync")
    assert_same_transitions(_canonical(_dataset(tmp_path / "multi_sync", 2)), alone)
    # The distributed collector's mp launcher, from the script as a user starts it.
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), *SMALL, *mixed, "algo.workers=2",
           "algo.collector=distributed", f"hydra.run.dir={tmp_path / 'distributed'}"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert_same_transitions(_canonical(_dataset(tmp_path / "distributed", 2)), alone)
