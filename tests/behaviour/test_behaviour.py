"""The behaviour record: metrics extraction, the comparison's verdicts, one real case against the record."""

import json

import pytest

from torchrl_il.testing.behaviour import (
    CASES,
    BehaviourError,
    Comparison,
    classify,
    compare_metrics,
    default_record_path,
    extract_metrics,
    load_record,
    record_payload,
    run_case,
    section_metrics,
    select_cases,
)

RESULTS = {
    "config_hash": "abc",
    "config": {"train": {"steps": 20}, "seed": 0},
    "backbone": {"name": "mlp", "length": 1},
    "algo_settings": {"bc_steps": 20},
    "task": "point_mass_easy",
    "seed": 0,
    "eval": {"return_mean": 1.5, "success_rate": None, "episodes": 2, "eval_s": 0.3, "outcomes": None},
    "eval_sample": {"return_mean": 0.5, "eval_s": 1.2},
    "data": {"expert_labels": 100},
    "rounds": [{"eval": {"return_mean": 1.0}, "time_s": 2.0, "updates_per_s": 800.0, "stamp": {"wall": 3}},
               {"eval": {"return_mean": 2.0}, "done": True}],
    "time": {"total_s": 4.0, "train_s": 1.0},
    "train_time": 9.0,
}


def test_extraction_drops_timings_config_and_strings():
    assert extract_metrics(RESULTS) == {
        "data/expert_labels": 100,
        "eval/episodes": 2,
        "eval/outcomes": None,
        "eval/return_mean": 1.5,
        "eval/success_rate": None,
        "eval_sample/return_mean": 0.5,
        "rounds/0/eval/return_mean": 1.0,
        "rounds/0/stamp/wall": 3,
        "rounds/1/done": True,
        "rounds/1/eval/return_mean": 2.0,
        "seed": 0,
    }
    # A nested key named "config" is a metric like any other; only the top-level echo goes.
    assert extract_metrics({"eval": {"config": 1}}) == {"eval/config": 1}


def test_identical_metrics_are_the_same():
    a = extract_metrics(RESULTS)
    result = compare_metrics(a, dict(a))
    assert result == Comparison("same")
    assert result.line("bc") == "bc: same"


def test_round_off_is_close_and_names_the_key():
    a = {"eval/return_mean": 1.5, "data/labels": 100}
    result = compare_metrics(a, {"eval/return_mean": 1.5 * (1 + 1e-9), "data/labels": 100})
    assert result.status == "close"
    assert [k for k, _, _ in result.differences] == ["eval/return_mean"]
    # Near zero the absolute tolerance decides: 1e-39 against 0.0 is round-off.
    assert compare_metrics({"r": 4.5e-39}, {"r": 0.0}).status == "close"


@pytest.mark.parametrize("now, key", [
    ({"eval/return_mean": 1.5 * (1 + 1e-5), "data/labels": 100}, "eval/return_mean"),
    ({"eval/return_mean": 1.5, "data/labels": 101}, "data/labels"),
    ({"eval/return_mean": 1.5, "data/labels": 100.0}, "data/labels"),  # int became float
    ({"eval/return_mean": None, "data/labels": 100}, "eval/return_mean"),
    ({"eval/return_mean": 1.5}, "data/labels"),  # a metric disappeared
    ({"eval/return_mean": 1.5, "data/labels": 100, "data/new": 1}, "data/new"),  # a metric appeared
])
def test_a_change_differs_and_names_the_key(now, key):
    result = compare_metrics({"eval/return_mean": 1.5, "data/labels": 100}, now)
    assert result.status == "DIFFERS"
    assert [k for k, _, _ in result.differences] == [key]
    assert key in result.line("case")


def test_differs_lists_the_first_keys_with_both_values():
    recorded = {f"k{i}": float(i) for i in range(5)}
    now = {f"k{i}": float(i) + 1 for i in range(5)}
    line = compare_metrics(recorded, now).line("dart")
    assert line == ("dart: DIFFERS: k0 recorded 0.0 now 1.0; k1 recorded 1.0 now 2.0; "
                    "k2 recorded 2.0 now 3.0; and 2 more")


def test_expected_differences_and_missing_cases():
    table = {"bc_cvae": "kl_weight default 1.0 -> 0.25"}
    changed = classify("bc_cvae", {"r": 1.0}, {"r": 2.0}, expected=table)
    assert changed.status == "expected difference" and changed.reason == table["bc_cvae"]
    assert changed.line("bc_cvae").startswith("bc_cvae: expected difference (kl_weight default 1.0 -> 0.25): r ")
    assert classify("bc_mog", {"r": 1.0}, {"r": 2.0}, expected=table).status == "DIFFERS"
    unmet = classify("bc_cvae", {"r": 1.0}, {"r": 1.0}, expected=table)
    assert unmet.status == "same" and "a difference was expected" in unmet.reason
    assert classify("new_case", None, {"r": 1.0}).status == "missing"


def test_case_names_are_unique_and_selectable():
    names = [c.name for c in CASES]
    assert len(names) == len(set(names))
    assert [c.name for c in select_cases("hg_dagger")] == [n for n in names if "hg_dagger" in n]
    with pytest.raises(BehaviourError, match=r"^--only 'nothing' matches no case; cases: bc_gaussian, "):
        select_cases("nothing")


def test_the_record_covers_every_case_and_round_trips(tmp_path):
    record = load_record(default_record_path())
    assert set(record) == {c.name for c in CASES}
    assert all(record[c.name] for c in CASES)
    # The killed-and-resumed DAgger run ends where the uninterrupted one does.
    assert record["dagger_killed_resumed"] == record["dagger_workers0"]
    path = tmp_path / "r.json"
    path.write_text(json.dumps(record_payload(record)))
    assert load_record(path) == record
    path.write_text("{}")
    with pytest.raises(BehaviourError, match=r"is not a behaviour record"):
        load_record(path)


@pytest.mark.slow
def test_cheapest_case_matches_the_record():
    (case,) = [c for c in CASES if c.name == "bc_gaussian"]
    recorded = load_record(default_record_path())[case.name]
    result = classify(case.name, recorded, run_case(case, timeout=120))
    assert result.status in ("same", "close"), result.line(case.name)


PAGE = """## A study

Produced by:

```bash
python scripts/study.py 12 runs --doc docs/results.md
```

From 10 demonstrations, in 3.5 minutes per run.

| task | backbone | return | per seed | minutes per run | share |
|---|---|---|---|---|---|
| cartpole_balance | history k=4 | 0.510 ± 0.025 | 0.50, 0.52 | 2.0 | 100% (1 of 1) |
| cartpole_balance | mlp | 1,250 | nan | 1.5 | 40% |

- lstm: success 95%, at least 90%: yes.
![figure](study.png)
"""


def test_section_metrics_read_numbers_and_labels_not_commands_or_timings():
    assert section_metrics(PAGE) == {
        "table0/0/task": "cartpole_balance",
        "table0/0/backbone": "history k=4",
        "table0/0/return/0": 0.51,
        "table0/0/return/1": 0.025,
        "table0/0/per seed/0": 0.5,
        "table0/0/per seed/1": 0.52,
        "table0/0/share": "100% (1 of 1)",
        "table0/1/task": "cartpole_balance",
        "table0/1/backbone": "mlp",
        "table0/1/return": 1250.0,
        "table0/1/per seed": pytest.approx(float("nan"), nan_ok=True),
        "table0/1/share": 40.0,
        "text/15/0": 95.0,
        "text/15/1": 90.0,
    }


def test_analysis_cases_name_their_folders_by_placeholder():
    analysis = [c for c in CASES if c.kind == "analysis"]
    assert {c.script for c in analysis} == {"compounding_error.py", "multimodal.py", "nonmarkov.py", "adversarial.py"}
    for case in analysis:
        assert bool(case.runs) + (case.inputs is not None) <= 1
        assert "{doc}" in case.args
        if case.runs or case.inputs:
            assert "{runs}" in case.args


@pytest.mark.slow
def test_cheapest_analysis_case_matches_the_record():
    (case,) = [c for c in CASES if c.name == "analysis_nonmarkov_copycat"]
    recorded = load_record(default_record_path())[case.name]
    result = classify(case.name, recorded, run_case(case, timeout=120))
    assert result.status in ("same", "close"), result.line(case.name)
