"""The run contract: one Hydra run from config to ``results.json``.

:func:`run` validates the config, builds the task, expert and logger, hands over
to the selected algorithm, evaluates the learner, the expert and a uniformly
random policy on the same seeds, and writes ``results.json`` atomically, only
once everything succeeded.
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path

import mujoco
import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_il.algorithms import ALGORITHMS, RunContext
from torchrl_il.config import validate
from torchrl_il import __version__
from torchrl_il.envs import EnvPool, make_env
from torchrl_il.evaluation import EvalResult, evaluate, normalized_return
from torchrl_il.evaluation.reference import ReferenceCache
from torchrl_il.experts import expert_options, make_expert
from torchrl_il.io import atomic_write_json
from torchrl_il.loggers import make_logger
from torchrl_il.policies import UniformRandomPolicy
from torchrl_il.runs import RunFolder, check_output_dir
from torchrl_il.sweeps import config_hash, finish_job, skip_if_finished, start_job

__all__ = ["RESULTS_FILE", "reference_key", "run"]

RESULTS_FILE = "results.json"
CHECKPOINT_FILE = "checkpoint.pt"
log = logging.getLogger(__name__)


def _eval_fields(result, expert_mean: float, random_mean: float) -> dict:
    fields = result.summary()
    fields["normalized_return"] = normalized_return(result.return_mean, expert_mean, random_mean)
    return fields


def run(cfg: DictConfig, output_dir: str | Path, *, group: str | None = None) -> dict:
    """Runs one experiment and writes ``output_dir/results.json``.

    The places the run writes are checked before any work starts, and the run
    folder is locked while the run writes it (:mod:`torchrl_il.runs`).

    Args:
        cfg: the composed config (``conf/config.yaml`` and overrides).
        output_dir: the run directory (Hydra's).
        group: the wandb group, shared by the runs of one multirun.

    Returns:
        The results dictionary that was written, or the one found in ``output_dir`` when it
        already holds this config's results (the run is then skipped: :mod:`torchrl_il.sweeps`).

    Raises:
        OutputPathError: the run folder cannot be written, or ``results.json`` or
            ``checkpoint.pt`` in it is a folder.
        RunFolderBusy: another run is writing the folder.
    """
    validate(cfg)
    output_dir = check_output_dir(output_dir, files=(RESULTS_FILE, CHECKPOINT_FILE))
    with RunFolder(output_dir):
        finished = skip_if_finished(cfg, output_dir)  # a finished job of a restarted sweep
        if finished is not None:
            return finished
        return _run(cfg, output_dir, group=group)


def _run_logger(cfg: DictConfig, output_dir: Path, group: str | None, resolved: dict):
    """The run's metric logger, named after its task, algorithm, head, backbone and seed."""
    task = cfg.env.name
    backbone_name = OmegaConf.select(cfg, "backbone.name", default="mlp")
    backbone_tag = "" if backbone_name == "mlp" else f"-{backbone_name}"
    return make_logger(
        cfg.logger.kind,
        log_dir=output_dir,
        exp_name=f"{task}-{cfg.algo.name}-{cfg.policy.name}{backbone_tag}-s{cfg.seed}",
        project=cfg.logger.project,
        group=group,
        tags=(task, cfg.algo.name, cfg.policy.name, *([backbone_name] if backbone_tag else [])),
        config=resolved,
        mode=cfg.logger.mode,
    )


def _results(cfg: DictConfig, resolved: dict, expert_eval, random_eval, outcome, final_sample: dict | None,
             times: dict) -> dict:
    """What ``results.json`` holds."""
    results = {
        "config_hash": config_hash(cfg),
        "config": resolved,
        "task": cfg.env.name,
        "algo": cfg.algo.name,
        "policy": cfg.policy.name,
        "backbone": OmegaConf.to_container(cfg.backbone, resolve=True) if "backbone" in cfg else {"name": "mlp"},
        "seed": int(cfg.seed),
        "expert": {
            "return_mean": expert_eval.return_mean,
            "return_std": expert_eval.return_std,
            "episodes": expert_eval.episodes,
        },
        "random": {"return_mean": random_eval.return_mean, "return_std": random_eval.return_std},
        "eval": outcome.eval,
        **({"eval_sample": final_sample} if final_sample is not None else {}),
        "data": outcome.data,
        "time": times,
    }
    if outcome.rounds is not None:
        results["rounds"] = outcome.rounds
    if outcome.evaluations is not None:  # evaluations along the run (algo=gail: against environment steps)
        results["evaluations"] = outcome.evaluations
    if outcome.algo_settings is not None:  # the settings that tell variants of one algorithm apart
        results["algo_settings"] = outcome.algo_settings
    return results


def reference_key(cfg: DictConfig, policy: str) -> dict:
    """What the reference evaluation ``policy`` (``"expert"`` or ``"random"``) of a run depends on.

    The task, the run seed (it seeds the random policy and a noisy expert), the
    evaluation seeds and episodes, the versions of the library and the simulator,
    and for the expert its kind and settings (a ``learned`` expert read from a file
    by the file's content). Two runs with the same key get the same returns.
    """
    key = {"policy": policy, "task": cfg.env.name, "seed": int(cfg.seed), "eval_seed": int(cfg.eval.seed),
           "episodes": int(cfg.eval.episodes), "max_steps": 1000,
           "versions": {"torchrl_il": __version__, "mujoco": mujoco.__version__, "torch": torch.__version__}}
    if policy == "expert":
        options = expert_options(cfg.expert, seed=cfg.seed)
        if options.get("path"):
            options["path_sha256"] = hashlib.sha256(Path(options["path"]).read_bytes()).hexdigest()
        key.update(expert=cfg.expert.kind, expert_options=options)
    return key


def _references(cfg: DictConfig, expert, eval_env) -> tuple[EvalResult, EvalResult]:
    """The expert's and the random policy's evaluations on the run's evaluation seeds, from the cache where there."""
    task, cache = cfg.env.name, ReferenceCache.default()

    def expert_eval() -> EvalResult:
        policy = make_expert(task, cfg.expert.kind, action_spec=expert.action_spec, action_key="action",
                             **expert_options(cfg.expert, seed=cfg.seed))
        return evaluate(policy, eval_env(), task=task)

    def random_eval() -> EvalResult:
        return evaluate(UniformRandomPolicy(expert.action_spec, seed=cfg.seed), eval_env(), task=task)

    return (cache.evaluate(reference_key(cfg, "expert"), expert_eval),
            cache.evaluate(reference_key(cfg, "random"), random_eval))


def _run(cfg: DictConfig, output_dir: Path, *, group: str | None) -> dict:
    """:func:`run` in its locked run folder."""
    start_job(cfg, output_dir)
    if cfg.train.threads:
        torch.set_num_threads(cfg.train.threads)
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    task = cfg.env.name
    env = make_env(task, seed=cfg.seed)
    expert = make_expert(task, cfg.expert.kind, action_spec=env.action_spec,
                         **expert_options(cfg.expert, seed=cfg.seed))
    resolved = OmegaConf.to_container(cfg, resolve=True)
    # The run's batched environments, built once: every evaluation re-seeds the same batch.
    envs = EnvPool()
    with _run_logger(cfg, output_dir, group, resolved) as logger, envs:
        def eval_env():
            return envs.get(task, seed=cfg.eval.seed, num_envs=cfg.eval.episodes)

        eval_kwargs = dict(task=task, tolerance=cfg.eval.tolerance)
        ref_start = time.perf_counter()
        expert_eval, random_eval = _references(cfg, expert, eval_env)
        ref_s = time.perf_counter() - ref_start

        def evaluate_learner(policy, interaction: str = "deterministic") -> dict:
            result = evaluate(policy, eval_env(), expert=expert, interaction=interaction, **eval_kwargs)
            return _eval_fields(result, expert_eval.return_mean, random_eval.return_mean)

        ctx = RunContext(cfg=cfg, env=env, expert=expert, logger=logger, output_dir=output_dir,
                         evaluate=evaluate_learner, envs=envs)
        outcome = ALGORITHMS[cfg.algo.name](ctx)
        final = outcome.eval
        final_sample = None
        if cfg.eval.sample and outcome.policy is not None:
            eval_start = time.perf_counter()
            final_sample = evaluate_learner(outcome.policy, interaction="random")
            logger.log({f"eval/sample_{k}": v for k, v in final_sample.items() if isinstance(v, (int, float))},
                       step=outcome.step)
            final_sample["eval_s"] = time.perf_counter() - eval_start
        if outcome.rounds is None:  # algorithms in rounds logged each round's evaluation
            logger.log({f"eval/{k}": v for k, v in final.items() if isinstance(v, (int, float))},
                       step=outcome.step)
        times = {"total_s": time.perf_counter() - t0, "train_s": outcome.train_s, "collect_s": outcome.collect_s,
                 "reference_eval_s": ref_s}
        results = _results(cfg, resolved, expert_eval, random_eval, outcome, final_sample, times)
        atomic_write_json(results, output_dir / RESULTS_FILE)
        finish_job(output_dir, results["config_hash"])
    env.close()
    log.info(
        "%s %s/%s seed %d: return %.1f (expert %.1f, random %.1f), normalized %.3f, "
        "disagreement %.3f, %d expert labels, %.1f s; results in %s",
        task, cfg.algo.name, cfg.policy.name, cfg.seed, final["return_mean"],
        expert_eval.return_mean, random_eval.return_mean, final["normalized_return"],
        final["disagreement_rate"], outcome.data["expert_labels"], results["time"]["total_s"],
        output_dir / RESULTS_FILE,
    )
    return results
