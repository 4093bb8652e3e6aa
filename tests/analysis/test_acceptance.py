"""The acceptance checks' commands and verdicts, on hand-made results (the runs themselves are the check's)."""

import json
from pathlib import Path

import pytest

from torchrl_il.analysis.acceptance import CHECKS, acceptance_command, acceptance_report, check_names, summarize_check


def _write(root: Path, check: str, task: str, seed: int, final: float, rounds: list[float]) -> None:
    run = root / check / f"{task}_s{seed}"
    run.mkdir(parents=True)
    results = {"task": task, "seed": seed, "eval": {"normalized_return": final},
               "rounds": [{"eval": {"normalized_return": v}, "data": {"expert_labels": 1000 * (i + 1)}}
                          for i, v in enumerate(rounds)]}
    (run / "results.json").write_text(json.dumps(results))


def test_commands_name_only_a_task_an_algorithm_and_a_budget():
    command = acceptance_command(CHECKS["dagger"], Path("/runs"))
    overrides = [a for a in command[3:] if not a.startswith(("hydra", "train.progress", "train.threads", "logger"))]
    assert overrides == ["algo=dagger", "algo.rounds=20", "env=cartpole_swingup,pendulum_swingup,reacher_easy,"
                         "reacher_hard", "seed=0,1,2,3,4,5,6,7,8,9"]
    with pytest.raises(ValueError, match="unknown check 'x'; valid checks: dagger, dagger_locomotion, bc, labels"):
        check_names("dagger,x")


def test_dagger_passes_only_with_every_hold_within_10k_and_confirmed(tmp_path):
    check = CHECKS["dagger"]
    for task in check.tasks:
        for seed in range(10):
            late = task == "reacher_hard" and seed == 3  # holds from 12k labels on: fails
            rounds = [0.5] * (11 if late else 4) + [0.97] * (9 if late else 16)
            _write(tmp_path, "dagger", task, seed, 0.98, rounds)
    text = acceptance_report(check, tmp_path)
    assert "| cartpole_swingup | 0.980 [0.980, 0.980] | " + " ".join(["5000"] * 10) + " | pass |" in text
    assert "12000" in text and "| FAIL |" in text and "3 of 4 tasks pass (FAIL)" in text


def test_bc_counts_tasks_at_0_8_on_each_half_of_the_seeds(tmp_path):
    check = CHECKS["bc"]
    for i, task in enumerate(check.tasks):
        for seed in range(10):
            value = 0.9 if i < 4 else 0.5
            if i == 3 and seed >= 5:
                value = 0.6  # the fourth task passes on seeds 0-4 only
            _write(tmp_path, "bc", task, seed, value, [value])
    text = acceptance_report(check, tmp_path)
    assert "seeds 0-4: 4 of 6 tasks at 0.8 or more (pass); seeds 5-9: 3 of 6 tasks at 0.8 or more (FAIL)" in text


def test_labels_compares_median_holds_and_never_credits_censoring(tmp_path):
    check = CHECKS["labels"]
    assert "algo.rounds=30" in acceptance_command(check, tmp_path) and "algo=bc" in acceptance_command(check, tmp_path)
    for task in check.tasks:
        for seed in range(5):
            _write(tmp_path, "dagger", task, seed, 0.98, [0.5] * 2 + [0.97] * 18)  # holds from 3000
            if task == "cartpole_swingup":  # BC never holds: 30000 at least, a ratio of 10
                bc = [0.5] * 30
            elif task == "pendulum_swingup":  # BC holds from 9000: a ratio of 3, enough
                bc = [0.5] * 8 + [0.97] * 22
            elif task == "reacher_easy":  # BC holds from 6000: a ratio of 2
                bc = [0.5] * 5 + [0.97] * 25
            else:  # BC reaches late, unconfirmed (at least 25000); DAgger's seed 0 is missing
                bc = [0.5] * 24 + [0.97] * 6
            _write(tmp_path, "labels", task, seed, bc[-1], bc)
    (tmp_path / "dagger" / "reacher_hard_s0" / "results.json").unlink()
    text = acceptance_report(check, tmp_path)
    assert "| cartpole_swingup | " + " ".join(["3000"] * 5) + " | - - - - - | 3000 | 30000 | at least 10.0 | pass |" in text
    assert "| pendulum_swingup | " in text and "| 3000 | 9000 | 3.0 | pass |" in text
    assert "| 3000 | 6000 | 2.0 | FAIL |" in text
    assert "| reacher_hard | 4 of 5 seeds of both |" in text
    assert "2 of 4 tasks with DAgger at a third of BC's labels or less (pass)" in text


def test_a_check_not_run_yet_reports_its_missing_runs(tmp_path):
    text = acceptance_report(CHECKS["dagger_locomotion"], tmp_path)
    assert "| cheetah_run | 0 of 10 runs | | |" in text and "0 of 2 tasks pass (FAIL)" in text
    (tmp_path / "labels" / "cartpole_swingup_s0").mkdir(parents=True)  # started, nothing finished
    assert "| cartpole_swingup | 0 of 5 seeds of both |" in acceptance_report(CHECKS["labels"], tmp_path)


def test_a_complete_check_is_kept_and_read_back_without_its_runs(tmp_path):
    check, kept = CHECKS["dagger_locomotion"], tmp_path / "kept"
    for task in check.tasks:
        for seed in range(9):
            _write(tmp_path / "runs", check.name, task, seed, 0.97, [0.5, 0.97])
    assert summarize_check(check, tmp_path / "runs", kept) is None  # 18 of 20 runs: nothing kept
    for task in check.tasks:
        _write(tmp_path / "runs", check.name, task, 9, 0.99, [0.5, 0.99])
    path = summarize_check(check, tmp_path / "runs", kept)
    assert path == kept / "dagger_locomotion.json"
    # The runs gone, the kept summary gives the same verdicts.
    assert acceptance_report(check, tmp_path / "elsewhere", kept) == acceptance_report(check, tmp_path / "runs")
    assert "| cheetah_run | 0.972 [0.970, 0.990] |" in acceptance_report(check, tmp_path / "elsewhere", kept)
