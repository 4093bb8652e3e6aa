"""Per-task defaults: the task registration is the one source, ``conf/env`` states it, options override it."""

from pathlib import Path

import pytest
from hydra import compose, initialize
from omegaconf import OmegaConf

from torchrl_il.config import ConfigError, register_configs, validate
from torchrl_il.envs import angle_dims, get_task, list_tasks
from torchrl_il.experts.registry import scripted_expert

register_configs()
CONF = Path(__file__).resolve().parents[2] / "conf"


def _compose(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize("task", list_tasks())
def test_conf_env_states_the_registered_defaults(task):
    node = OmegaConf.load(CONF / "env" / f"{task}.yaml")
    defaults = get_task(task).defaults()
    assert {key: node[key] for key in defaults} == defaults


@pytest.mark.parametrize("task", list_tasks())
def test_registered_defaults_are_the_task_facts(task):
    defaults = get_task(task).defaults()
    assert defaults["angles"] == ("sincos" if angle_dims(task) else "raw")
    assert defaults["expert"] == ("learned" if scripted_expert(task) is None else "scripted")


@pytest.mark.parametrize("task", list_tasks())
def test_a_run_takes_the_task_defaults(task):
    cfg = _compose(f"env={task}", "algo=dagger")
    validate(cfg)
    defaults = get_task(task).defaults()
    assert cfg.expert.kind == defaults["expert"]
    assert cfg.backbone.angles == defaults["angles"]
    assert cfg.algo.episode_steps == defaults["episode_steps"]


def test_options_override_the_task_defaults():
    cfg = _compose("env=reacher_hard", "algo=dagger", "backbone.angles=raw", "algo.episode_steps=250")
    assert (cfg.backbone.angles, cfg.algo.episode_steps) == ("raw", 250)
    cfg = _compose("env=cheetah_run", "expert=noisy")
    assert cfg.expert.kind == "noisy"  # wrapping the task's own, learned, expert
    cfg = _compose("env=cheetah_run", "expert=scripted")
    assert cfg.expert.kind == "scripted"  # refused when the expert is built, in one line
    cfg = _compose("env=reacher_easy", "env.angles=raw", "env.episode_steps=80", "algo=dart")
    assert (cfg.backbone.angles, cfg.algo.episode_steps) == ("raw", 80)


def test_a_bad_task_default_is_refused():
    with pytest.raises(ConfigError, match=r"unknown env.angles .cossin.; valid choices: raw, sincos"):
        validate(_compose("env.angles=cossin"))
    with pytest.raises(ConfigError, match="env.episode_steps must be at least 1"):
        validate(_compose("env.episode_steps=0"))
