"""One reader of a run folder: results, rounds, config, status, overrides and saved policies."""

import json
from pathlib import Path

import pytest
import yaml

from torchrl_il.run_dir import RunDir, read_json_object
from torchrl_il.sweeps import read_sweep


def write_run(folder: Path, results: dict | None = None, config: dict | None = None, status: dict | None = None,
              overrides: list[str] | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if results is not None:
        (folder / "results.json").write_text(json.dumps(results))
    if config is not None or overrides is not None:
        (folder / ".hydra").mkdir(exist_ok=True)
    if config is not None:
        (folder / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    if overrides is not None:
        (folder / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    if status is not None:
        (folder / "status.json").write_text(json.dumps(status))
    return folder


def test_a_finished_run_reads_its_results_rounds_and_config(tmp_path):
    rounds = [{"round": 0, "data": {"expert_labels": 100}}, {"round": 1, "data": {"expert_labels": 200}}]
    folder = write_run(tmp_path / "run", {"task": "t", "rounds": rounds},
                       {"env": {"name": "t"}, "seed": 3, "tag": "${env.name}"})
    run = RunDir(folder)
    assert run.finished and run.results["task"] == "t"
    assert run.rounds == rounds
    # Plain values, interpolations left as written: nothing resolved, nothing built.
    assert run.config == {"env": {"name": "t"}, "seed": 3, "tag": "${env.name}"}
    assert run.checkpoint_file == folder / "checkpoint.pt"
    assert run.round_policy_file(7) == folder / "interactive" / "policies" / "round_007.pt"


def test_round_policies_are_those_saved(tmp_path):
    rounds = [{"round": r} for r in range(3)]
    run = RunDir(write_run(tmp_path / "run", {"rounds": rounds}))
    for r in (0, 2):
        run.round_policy_file(r).parent.mkdir(parents=True, exist_ok=True)
        run.round_policy_file(r).write_bytes(b"")
    assert [(rec["round"], path.name) for rec, path in run.round_policies()] == [(0, "round_000.pt"),
                                                                                 (2, "round_002.pt")]


def test_an_unfinished_run_has_no_results(tmp_path):
    run = RunDir(write_run(tmp_path / "run", status={"status": "running", "overrides": ["seed=1"]}))
    assert not run.finished and run.results is None and run.rounds == [] and run.config is None
    assert run.status["status"] == "running" and run.overrides == ["seed=1"]
    (run.path / "results.json").write_text("[1, 2]")  # not an object: not results
    assert RunDir(run.path).results is None


def test_overrides_fall_back_to_hydras_file(tmp_path):
    run = RunDir(write_run(tmp_path / "run", overrides=["seed=2", "env=x"]))
    assert run.status == {} and run.overrides == ["seed=2", "env=x"]
    assert RunDir(tmp_path / "nowhere").overrides is None


def test_results_given_by_the_caller_are_not_read_again(tmp_path):
    run = RunDir(write_run(tmp_path / "run", {"task": "on disk"}), results={"task": "given"})
    assert run.results == {"task": "given"}


def test_the_config_is_read_with_a_safe_loader(tmp_path):
    marker = tmp_path / "marker"
    folder = write_run(tmp_path / "run", {"task": "t"})
    (folder / ".hydra").mkdir()
    (folder / ".hydra" / "config.yaml").write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(yaml.YAMLError):
        RunDir(folder).config
    assert not marker.exists()


def test_read_json_object(tmp_path):
    assert read_json_object(tmp_path / "missing.json") is None
    (tmp_path / "a.json").write_text("{not json")
    assert read_json_object(tmp_path / "a.json") is None
    (tmp_path / "b.json").write_text('{"x": 1}')
    assert read_json_object(tmp_path / "b.json") == {"x": 1}


def test_a_sweeps_finished_runs_as_run_dirs(tmp_path):
    write_run(tmp_path / "0", {"seed": 0}, {"seed": 0})
    write_run(tmp_path / "1", {"seed": 1}, {"seed": 1})
    write_run(tmp_path / "2", status={"status": "failed", "overrides": ["seed=2"]})
    contents = read_sweep(tmp_path)
    assert contents.run_dirs == [RunDir(tmp_path / "0"), RunDir(tmp_path / "1")]
    assert [run.config["seed"] for run in contents.run_dirs] == [0, 1]
    assert [run.results["seed"] for run in contents.run_dirs] == [0, 1]
    assert [job.path.name for job in contents.missing] == ["2"]
    assert contents.missing[0].overrides == ["seed=2"]
