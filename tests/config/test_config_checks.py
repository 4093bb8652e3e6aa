"""Config values are checked in one line: non-finite floats, batch sizes, untrained runs, hidden schemas."""

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from torchrl_il.config import ConfigError, instantiate, register_configs, resolve_target, validate

register_configs()
ROOT = Path(__file__).resolve().parents[2]
GROUPS = ("env", "expert", "policy", "backbone", "algo", "logger")


def _compose(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["algo=dart", "algo.noise_std=nan"], "algo.noise_std"),
        (["train.lr=inf"], "train.lr"),
        (["train.lr=-inf"], "train.lr"),
        (["eval.tolerance=nan"], "eval.tolerance"),
        (["expert.noise_std=inf"], "expert.noise_std"),
        (["policy.scale_lb=nan"], "policy.scale_lb"),
        (["algo=hg_dagger", "algo.threshold=nan"], "algo.threshold"),
        (["algo=gail", "algo.gamma=inf"], "algo.gamma"),
        (["policy=realnvp", "policy.max_log_scale=-inf"], "policy.max_log_scale"),
        (["loss.label_margin=nan"], "loss.label_margin"),
    ],
)
def test_every_non_finite_float_is_refused(overrides, key):
    cfg = _compose(*overrides)
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    value = OmegaConf.select(cfg, key)
    assert str(err.value) == f"{key} must be a finite number, got {value}"


def test_finite_floats_pass():
    validate(_compose("algo=dart", "algo.noise_std=0.3", "train.lr=3e-4"))


def test_a_batch_that_cannot_fit_in_memory_is_refused_before_anything_runs():
    with pytest.raises(ConfigError) as err:
        validate(_compose("train.batch_size=1000000000"))
    message = str(err.value)
    assert message.startswith("train.batch_size=1000000000 needs about ") and "GiB of memory" in message
    assert "\n" not in message
    validate(_compose("train.batch_size=65536"))


@pytest.mark.parametrize("overrides, message", [
    (["train.steps=0"], "train.steps=0: the policy is not trained"),
    (["algo=dagger", "algo.steps_per_round=0"], "algo.steps_per_round=0: the policy is not trained in any round"),
])
def test_an_untrained_run_is_announced(caplog, overrides, message):
    with caplog.at_level(logging.WARNING, logger="torchrl_il"):
        validate(_compose(*overrides))
    assert any(message in r.getMessage() and r.levelno == logging.WARNING for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="torchrl_il"):
        validate(_compose())
    assert not any("not trained" in r.getMessage() for r in caplog.records)


def test_batch_size_above_the_training_transitions_is_refused(tmp_path):
    from torchrl_il.experiment import run

    cfg = _compose("env=cartpole_balance", "data.num_demos=1", "data.val_episodes=0", "train.batch_size=5000",
                   "train.steps=1", "eval.episodes=1", "eval.sample=false", "logger=none",
                   "train.progress=false", "env.num_envs=1", "policy.num_cells=[8,8]")
    with pytest.raises(ConfigError) as err:
        run(cfg, tmp_path)
    assert str(err.value).startswith("train.batch_size=5000 is above the 1000 training transitions of the 1 "
                                     "demonstrations (data.num_demos)")
    assert not (tmp_path / "checkpoint.pt").exists() and not (tmp_path / "results.json").exists()


@pytest.mark.parametrize("group", GROUPS)
def test_schemas_are_no_choice_of_a_group(group):
    from hydra.core.config_store import ConfigStore

    stored = ConfigStore.instance().repo.get(group, {})  # the schemas sit at the root, in no group
    assert not [name for name in stored if name.startswith(("base_", "schema_"))]
    for name in (f"base_{group}", f"schema_{group}"):
        with pytest.raises(ConfigCompositionException):
            _compose(f"{group}={name}")


@pytest.mark.slow
def test_env_base_env_lists_only_real_choices():
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "train.py"), "env=base_env"],
                          capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "Could not find 'env/base_env'" in proc.stderr
    options = proc.stderr.split("Available options in 'env':", 1)[1].split("\n\n")[0].split()
    assert "cartpole_swingup" in options and "cheetah_run" in options
    assert not [o for o in options if o.startswith(("base", "schema"))]


@pytest.mark.parametrize("target, why", [
    ("os.system", "it is outside the torchrl_il package"),
    ("builtins.exec", "it is outside the torchrl_il package"),
    ("builtins.open", "it is outside the torchrl_il package"),
    ("torchrl_il.io.os.system", "torchrl_il.io.os is not defined in torchrl_il"),
    ("torchrl_il.io.torch.load", "torchrl_il.io.torch is not defined in torchrl_il"),
    ("torchrl_il.io._umask", "'_umask' is not a public name"),
    ("torchrl_il.policies.__builtins__", "'__builtins__' is not a public name"),
    ("torchrl_il.nothing.here", "torchrl_il.nothing does not exist"),
    ("torchrl_il.policies.POLICIES", "torchrl_il.policies.POLICIES is not defined in torchrl_il"),
    ("torchrl_il.io", "it is not a callable"),
])
def test_targets_outside_the_package_are_refused(target, why):
    with pytest.raises(ConfigError) as err:
        instantiate(OmegaConf.create({"_target_": target}))
    assert str(err.value).startswith(f"_target_ {target!r} is refused: {why}; ")
    assert "\n" not in str(err.value)


def test_nested_target_and_unknown_options_are_refused():
    node = {"_target_": "torchrl_il.policies.make_gaussian_policy",
            "num_cells": [{"_target_": "builtins.open", "file": "x", "mode": "w"}]}
    with pytest.raises(ConfigError, match=r"its options hold a _target_ of their own \(num_cells\[0\]\._target_\)"):
        instantiate(OmegaConf.create(node))
    with pytest.raises(ConfigError, match="cannot take these options: got an unexpected keyword argument 'bogus'"):
        instantiate(OmegaConf.create({"_target_": "torchrl_il.policies.make_gaussian_policy", "bogus": 1}),
                    observation_spec=None, action_spec=None)


def test_a_public_target_of_the_package_resolves():
    from torchrl_il.policies import make_gaussian_policy
    from torchrl_il.policies.multimodal import make_mog_policy

    assert resolve_target("torchrl_il.policies.make_gaussian_policy") is make_gaussian_policy
    assert resolve_target("torchrl_il.policies.multimodal.make_mog_policy") is make_mog_policy


@pytest.mark.parametrize("target, message", [
    ("os.system", "_target_ 'os.system' is refused: it is outside the torchrl_il package"),
    ("torchrl_il.io.atomic_write_json", "policy._target_ 'torchrl_il.io.atomic_write_json' is not a policy factory"),
])
def test_validate_refuses_a_policy_target_that_is_not_a_policy(target, message):
    with pytest.raises(ConfigError, match=message):
        validate(_compose(f"policy._target_={target}"))


@pytest.mark.parametrize("name", ["lr", "gamma", "tau", "alpha_init", "updates_per_frame"])
def test_sac_settings_refuse_non_finite_floats(name):
    from torchrl_il.trainers import SACSettings

    with pytest.raises(ValueError, match=f"^sac.{name} must be a finite number, got nan$"):
        SACSettings(**{name: float("nan")})


@pytest.mark.parametrize("overrides, message", [
    (["policy=mog", "policy.chunk=4"], "policy.chunk=4 is not available with policy=mog; the heads that take "
                                       "action chunks: gaussian, deterministic, diffusion, act"),
    (["policy.chunk=0"], "policy.chunk must be an integer of at least 1, got 0"),
    (["policy.chunk=4", "policy.execute=5"], "policy.execute must be in [1, policy.chunk=4], got 5"),
    (["policy.execute=2"], "policy.execute must be in [1, policy.chunk=1], got 2"),
    (["policy=diffusion", "policy.chunk=4", "policy.execute=2", "policy.temporal_ensemble=0.1"],
     "policy.temporal_ensemble plans at every step; it cannot be set beside policy.execute=2 (unset one of them)"),
    (["policy.chunk=4", "policy.temporal_ensemble=-0.5"], "policy.temporal_ensemble must be at least 0, got -0.5"),
    (["policy.temporal_ensemble=0.1"], "policy.temporal_ensemble needs policy.chunk above 1 (a chunk of one "
                                       "action has nothing to ensemble)"),
    (["algo=hg_dagger_ensemble", "algo.ensemble_size=2", "policy.chunk=4"],
     "policy.chunk=4 is not available with algo.gate=ensemble (an ensemble's members do not carry a chunk from "
     "step to step); use policy.chunk=1"),
    (["algo=gail", "policy.chunk=4"], "policy.chunk=4 is not available with algo=gail (its actor is a one-step "
                                      "Gaussian); use policy.chunk=1"),
    (["algo=bc_corrective", "policy.chunk=4"], "policy.chunk=4 needs the steps that follow each labelled state, "
                                               "and algo=bc_corrective labels perturbed states that no trajectory "
                                               "continues; use policy.chunk=1"),
    (["algo=dagger", "algo.workers=2", "policy.chunk=4"],
     "policy.chunk=4 with algo=dagger labels each state with the expert's own rollout from a copy of its "
     "environment, made in the collecting process; use algo.workers=0"),
])
def test_chunking_options_are_checked_in_one_line(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate(_compose(*overrides))
    assert str(err.value) == message


@pytest.mark.parametrize("overrides", [
    [],
    ["policy.chunk=4"],
    ["policy=deterministic", "policy.chunk=8", "policy.execute=1"],
    ["policy=diffusion", "policy.chunk=4", "policy.temporal_ensemble=0.0"],
    ["policy=mog", "policy.chunk=1", "policy.execute=1"],
    ["algo=dagger", "policy.chunk=4", "backbone=history"],
])
def test_chunking_options_that_go_together_pass(overrides):
    validate(_compose(*overrides))


@pytest.mark.parametrize("overrides, message", [
    (["env=gym_pendulum", "algo=bc_corrective"],
     "algo=bc_corrective perturbs dm-control physics states, which env=gym_pendulum (a TorchRL task) has none of; "
     "use algo=bc, dagger or dart"),
    (["env=gym_pendulum", "algo=dagger", "policy.chunk=4"],
     "policy.chunk=4 with algo=dagger labels chunks from restored dm-control physics states, which "
     "env=gym_pendulum (a TorchRL task) has none of; use policy.chunk=1 or algo=bc"),
])
def test_what_needs_dm_control_physics_is_refused_on_a_torchrl_task(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate(_compose(*overrides))
    assert str(err.value) == message


@pytest.mark.parametrize("overrides", [
    ["env=gym_pendulum"],
    ["env=gym_pendulum", "algo=dagger"],
    ["env=gym_pendulum", "algo=dart"],
    ["env=gym_pendulum", "policy.chunk=4"],  # BC's chunks are the demonstrations' own next labels
])
def test_a_torchrl_task_takes_what_needs_no_physics(overrides):
    validate(_compose(*overrides))


@pytest.mark.parametrize("overrides, message", [
    (["train.device=tpu"], "unknown train.device 'tpu'; valid choices: auto, cpu, cuda"),
    (["algo=dagger", "algo.collector=spark"], "unknown algo.collector 'spark'; valid choices: multi_sync, distributed"),
])
def test_an_unknown_device_or_collector_is_refused_naming_the_choices(overrides, message):
    with pytest.raises(ConfigError) as err:
        validate(_compose("env=cartpole_swingup", *overrides))
    assert str(err.value) == message


def test_cuda_is_refused_in_one_line_where_torch_sees_no_gpu():
    import torch

    cfg = _compose("env=cartpole_swingup", "train.device=cuda")
    if torch.cuda.is_available():
        validate(cfg)
        return
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    assert str(err.value) == "train.device=cuda, but torch sees no CUDA GPU here; use train.device=auto or cpu"
