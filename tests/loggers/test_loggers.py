import csv

import pytest

from torchrl_il.loggers import (
    LOGGER_KINDS,
    MetricLogger,
    make_logger,
    read_wandb_run,
    read_wandb_run_info,
)

LOGGED = {
    0: {"train/loss": 0.7, "eval/return": 12.5},
    10: {"train/loss": 0.3, "eval/return": 40.25},
    20: {"train/loss": 0.1, "eval/return": 77.125},
}
CONFIG = {"algo": {"name": "bc", "lr": 0.0003}, "seed": 3, "policy": {"hidden": [64, 64]}}


@pytest.fixture
def wandb_env(monkeypatch, tmp_path):
    """Sets wandb's environment so that a test sees make_logger's arguments win over it."""
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "elsewhere"))
    # wandb's service keeps its own debug log in the cache directory.
    monkeypatch.setenv("WANDB_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "run"


def _series(rows, name):
    return [(row[name.split("/")[0] + "/step"], row[name]) for row in rows if name in row]


def test_wandb_offline_records_exact_values_and_steps(wandb_env, capfd):
    with make_logger("wandb", log_dir=wandb_env, exp_name="bc-seed3") as logger:
        for step, metrics in LOGGED.items():
            logger.log(metrics, step=step)

    rows = read_wandb_run(wandb_env)
    assert _series(rows, "train/loss") == [(s, m["train/loss"]) for s, m in LOGGED.items()]
    assert _series(rows, "eval/return") == [(s, m["eval/return"]) for s, m in LOGGED.items()]
    assert [row["_step"] for row in rows] == [0, 1, 2]
    (run_file,) = wandb_env.glob("wandb/offline-run-*/run-*.wandb")
    assert read_wandb_run(run_file) == read_wandb_run(run_file.parent) == rows
    assert not (wandb_env.parent / "elsewhere").exists()
    assert capfd.readouterr() == ("", "")


def test_wandb_records_group_tags_and_config(wandb_env):
    logger = make_logger(
        "wandb",
        log_dir=wandb_env,
        exp_name="bc-seed3",
        project="il-tests",
        group="bc-cheetah",
        tags=("smoke", "cpu"),
        config=CONFIG,
    )
    logger.log_config({"seed": 4, "eval": {"episodes": 5}})
    logger.close()
    logger.close()

    info = read_wandb_run_info(wandb_env)
    assert (info.name, info.project, info.group, info.tags) == (
        "bc-seed3",
        "il-tests",
        "bc-cheetah",
        ("smoke", "cpu"),
    )
    assert info.config == {**CONFIG, "seed": 4, "eval": {"episodes": 5}}
    assert wandb_env.glob(f"wandb/offline-run-*-{info.run_id}/run-{info.run_id}.wandb")


def test_reader_joins_records_across_file_blocks(wandb_env):
    # The file is cut into 32 KiB blocks, and a record that crosses a block
    # boundary is split into chunks: the long config value spans several.
    config = {"notes": "".join(str(i % 10) for i in range(100_000))}
    with make_logger("wandb", log_dir=wandb_env, exp_name="long", config=config) as logger:
        for step in range(400):
            logger.log({"train/loss": step / 400}, step=step)

    (run_file,) = wandb_env.glob("wandb/offline-run-*/run-*.wandb")
    assert run_file.stat().st_size > 2 * 32768
    assert read_wandb_run_info(wandb_env).config == config
    expected = [(step, step / 400) for step in range(400)]
    assert _series(read_wandb_run(wandb_env), "train/loss") == expected


def test_reader_picks_the_latest_of_several_runs(wandb_env):
    for name in ("first", "second"):
        with make_logger("wandb", log_dir=wandb_env, exp_name=name) as logger:
            logger.log({"data/episodes": len(name)}, step=0)

    assert read_wandb_run_info(wandb_env).name == "second"
    assert _series(read_wandb_run(wandb_env), "data/episodes") == [(0, len("second"))]


def test_define_step_metric_sets_the_x_axis(wandb_env):
    with make_logger("wandb", log_dir=wandb_env, exp_name="dagger") as logger:
        logger.define_step_metric("data/expert_labels", metrics="eval/*")
        logger.log({"data/expert_labels": 1000}, step=0)
        logger.log({"eval/return": 5.0}, step=0)
        logger.log({"train/loss": 0.5}, step=7)
        with pytest.raises(ValueError, match="must come before logging eval/return"):
            logger.define_step_metric("data/rounds", metrics="eval/*")

    rows = read_wandb_run(wandb_env)
    # wandb fills in the step metric's last value on rows that lack it.
    assert [row.get("data/expert_labels") for row in rows] == [1000, 1000, None]


def test_wandb_disabled_writes_nothing(wandb_env):
    with make_logger("wandb", log_dir=wandb_env, exp_name="bc", mode="disabled") as logger:
        logger.define_step_metric("data/expert_labels")
        logger.log({"train/loss": 0.5}, step=0)
        logger.log_config(CONFIG)
    assert list(wandb_env.rglob("*.wandb")) == []


def test_csv_writes_each_value_at_its_step(tmp_path):
    with make_logger("csv", log_dir=tmp_path, exp_name="bc", config=CONFIG) as logger:
        logger.define_step_metric("data/expert_labels")
        for step, metrics in LOGGED.items():
            logger.log(metrics, step=step)
        with pytest.raises(ValueError, match="must come before logging train/loss"):
            logger.define_step_metric("data/rounds", metrics="train/*")

    scalars = tmp_path / "bc" / "scalars"
    for name in ("train/loss", "eval/return"):
        with open(scalars / f"{name}.csv", newline="") as f:
            written = [(int(step), float(value)) for step, value in csv.reader(f)]
        assert written == [(step, metrics[name]) for step, metrics in LOGGED.items()]
    hparams = (tmp_path / "bc" / "texts" / "hparams0.txt").read_text()
    assert "seed: 3" in hparams


def test_none_logs_nothing(tmp_path):
    with make_logger("none", log_dir=tmp_path, exp_name="bc", config=CONFIG) as logger:
        logger.define_step_metric("data/expert_labels")
        logger.log({"train/loss": 0.5}, step=0)
        logger.log_config(CONFIG)
        assert logger.torchrl_logger is None
    assert list(tmp_path.iterdir()) == []


def test_unknown_kind_names_the_choices(tmp_path):
    with pytest.raises(ValueError) as error:
        make_logger("tensorboard", log_dir=tmp_path, exp_name="bc")
    message = str(error.value)
    assert "\n" not in message
    assert "'tensorboard'" in message
    assert all(kind in message for kind in LOGGER_KINDS)


@pytest.mark.parametrize("kind", ["csv", "none"])
@pytest.mark.parametrize("name", ["loss", "training/loss", "Train/loss", "eval/step"])
def test_bad_metric_names_are_rejected(tmp_path, kind, name):
    with make_logger(kind, log_dir=tmp_path, exp_name="bc") as logger:
        with pytest.raises(ValueError, match="train/, eval/, data/, time/|reserved"):
            logger.log({"train/loss": 0.5, name: 1.0}, step=0)
        with pytest.raises(ValueError, match=repr(name)):
            logger.define_step_metric(name)
    assert not list(tmp_path.rglob("*.csv"))


def test_closed_logger_refuses_metrics():
    logger = MetricLogger(None)
    logger.close()
    with pytest.raises(RuntimeError, match="closed"):
        logger.log({"train/loss": 0.5}, step=0)
