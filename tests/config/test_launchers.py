"""The launcher configs: what a sweep's jobs get from ``conf/hydra/launcher/``, without a cluster."""

from __future__ import annotations

import warnings

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from torchrl_il.config import register_configs
from tests.config.test_quoted_commands import CONF

pytest.importorskip("hydra_plugins.hydra_submitit_launcher")


def _launcher(*overrides: str):
    register_configs()
    GlobalHydra.instance().clear()
    try:
        with warnings.catch_warnings(record=True) as caught:
            with initialize_config_dir(version_base=None, config_dir=str(CONF)):
                cfg = compose(config_name="config", overrides=list(overrides), return_hydra_config=True)
    finally:
        GlobalHydra.instance().clear()
    # Hydra's check of the file against the plugin's schema warns that it is deprecated; the warning is silenced.
    assert not [w for w in caught if "ConfigStore schema" in str(w.message)]
    return cfg.hydra.launcher


def _sbatch(launcher, folder, monkeypatch) -> str:
    """The sbatch script submitit writes for a job of this launcher config, as the plugin builds its executor."""
    import submitit
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
    from submitit.slurm.slurm import SlurmExecutor

    monkeypatch.setattr(SlurmExecutor, "affinity", classmethod(lambda cls: 1))  # as if srun were here

    params = OmegaConf.to_container(launcher, resolve=False)
    params.pop("_target_")
    params.pop("submitit_folder")
    executor = submitit.AutoExecutor(cluster="slurm", folder=folder,
                                     slurm_max_num_timeout=params.pop("max_num_timeout"))
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    params["name"] = "train"
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    return executor._executor._make_submission_file_text("python -m submitit.core._submit", "uid")


def test_every_preset_composes_with_each_launcher():
    for launcher in ("joblib", "submitit_local", "submitit_slurm"):
        node = _launcher("+experiment=demo", f"hydra/launcher={launcher}")
        assert node._target_.startswith("hydra_plugins.")
    assert _launcher("+experiment=demo").n_jobs == 2  # the presets' joblib: 2 jobs at a time
    assert _launcher("+experiment=demo", "hydra/launcher=submitit_local").cpus_per_task == 1


def test_the_slurm_defaults_give_one_cpu_a_time_limit_and_the_signal_before_it(tmp_path, monkeypatch):
    text = _sbatch(_launcher("hydra/launcher=submitit_slurm", "hydra.launcher.partition=cpu"), tmp_path, monkeypatch)
    for option in ("--cpus-per-task=1", "--mem=4GB", "--time=120", "--signal=USR2@120", "--partition=cpu",
                   "--ntasks-per-node=1", "--nodes=1"):
        assert f"#SBATCH {option}\n" in text, option
    assert "export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1\n" in text
    shorter = _sbatch(_launcher("hydra/launcher=submitit_slurm", "hydra.launcher.timeout_min=30",
                                "hydra.launcher.signal_delay_s=60"), tmp_path, monkeypatch)
    assert "#SBATCH --time=30\n" in shorter and "#SBATCH --signal=USR2@60\n" in shorter
