"""The run contract: one Hydra run from config to ``results.json``.

:func:`run` validates the config, builds the task, expert and logger, hands over
to the selected algorithm, evaluates the learner, the expert and a uniformly
random policy on the same seeds, and writes ``results.json`` atomically, only
once everything succeeded. A run sent SIGTERM or SIGUSR1 (SLURM's warnings before a
preemption or the time limit) saves its state at its next safe point and raises
:class:`~torchrl_il.runs.RunStopped` (``status.json`` says ``stopped``); started
again in the same folder it resumes from that state, and logs to the same wandb run.
"""

from __future__ import annotations

import contextlib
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
from torchrl_il.envs import EnvPool, get_task, make_env, rollout_steps
from torchrl_il.evaluation import EvalResult, dataset_normalized_score, evaluate, normalized_return
from torchrl_il.evaluation.background import (
    BackgroundEvaluator,
    Evaluation,
    background_wanted,
    can_evaluate_in_background,
)
from torchrl_il.evaluation.reference import ReferenceCache
from torchrl_il.experts import expert_options, make_expert
from torchrl_il.io import atomic_write_json
from torchrl_il.loggers import make_logger
from torchrl_il.policies import UniformRandomPolicy
from torchrl_il.run_dir import WANDB_RUN_FILE, RunDir
from torchrl_il.runs import RunFolder, RunStopped, StopRequest, check_output_dir
from torchrl_il.sweeps import config_hash, finish_job, mark_stopped, skip_if_finished, start_job

__all__ = ["RESULTS_FILE", "reference_key", "run"]

RESULTS_FILE = "results.json"
CHECKPOINT_FILE = "checkpoint.pt"
log = logging.getLogger(__name__)


def _eval_fields(result, expert_mean: float, random_mean: float) -> dict:
    fields = result.summary()
    fields["normalized_return"] = normalized_return(result.return_mean, expert_mean, random_mean)
    return fields


def run(cfg: DictConfig, output_dir: str | Path, *, group: str | None = None, multirun: bool = False) -> dict:
    """Runs one experiment and writes ``output_dir/results.json``.

    The places the run writes are checked before any work starts, and the run
    folder is locked while the run writes it (:mod:`torchrl_il.runs`).

    Args:
        cfg: the composed config (``conf/config.yaml`` and overrides).
        output_dir: the run directory (Hydra's).
        group: the wandb group, shared by the runs of one multirun.
        multirun: the run is a job of a multirun (``eval.background=auto`` then
            evaluates in the run's process: the launcher fills the cores).

    Returns:
        The results dictionary that was written, or the one found in ``output_dir`` when it
        already holds this config's results (the run is then skipped: :mod:`torchrl_il.sweeps`).

    Raises:
        OutputPathError: the run folder cannot be written, or ``results.json`` or
            ``checkpoint.pt`` in it is a folder.
        RunFolderBusy: another run is writing the folder.
        RunStopped: a signal of :data:`~torchrl_il.runs.STOP_SIGNALS` stopped the run, its
            state saved (to resume from when the run is started again in ``output_dir``).
    """
    validate(cfg)
    output_dir = check_output_dir(output_dir, files=(RESULTS_FILE, CHECKPOINT_FILE))
    with RunFolder(output_dir):
        finished = skip_if_finished(cfg, output_dir)  # a finished job of a restarted sweep
        if finished is not None:
            return finished
        try:
            with StopRequest():
                return _run(cfg, output_dir, group=group, multirun=multirun)
        except RunStopped as stopped:
            mark_stopped(output_dir, stopped)
            raise


def _run_logger(cfg: DictConfig, output_dir: Path, group: str | None, resolved: dict):
    """The run's metric logger, named after its task, algorithm, head, backbone and seed.

    A wandb run's id is kept in the run folder (``wandb_run.json``): a run started again
    there (resumed after a stop, a kill or a preemption) continues the same wandb run.
    """
    task = cfg.env.name
    saved_id = RunDir(output_dir).wandb_run_id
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
        run_id=saved_id,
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


def round_episodes(cfg: DictConfig) -> int:
    """The episodes of the evaluations along a run: ``min(eval.round_episodes, eval.episodes)``."""
    return min(int(cfg.eval.round_episodes), int(cfg.eval.episodes))


def reference_key(cfg: DictConfig, policy: str, episodes: int | None = None) -> dict:
    """What the reference evaluation ``policy`` (``"expert"`` or ``"random"``) of a run depends on.

    The task, the run seed (it seeds the random policy and a noisy expert), the
    evaluation seeds and episodes (``episodes``, by default the final evaluation's),
    the versions of the library and the simulator, and for the expert its kind and
    settings (a ``learned`` expert read from a file by the file's content). Two runs
    with the same key get the same returns.
    """
    episodes = int(cfg.eval.episodes) if episodes is None else int(episodes)
    versions = {"torchrl_il": __version__, "mujoco": mujoco.__version__, "torch": torch.__version__}
    if get_task(cfg.env.name).backend == "torchrl":  # a gymnasium task's dynamics are gymnasium's
        versions["gymnasium"] = _gymnasium_version()
    key = {"policy": policy, "task": cfg.env.name, "seed": int(cfg.seed), "eval_seed": int(cfg.eval.seed),
           "episodes": episodes, "max_steps": rollout_steps(cfg.env.name), "versions": versions}
    if policy == "expert":
        options = expert_options(cfg.expert, seed=cfg.seed)
        if options.get("path"):
            options["path_sha256"] = hashlib.sha256(Path(options["path"]).read_bytes()).hexdigest()
        key.update(expert=cfg.expert.kind, expert_options=options)
    return key


def _gymnasium_version() -> str | None:
    try:
        from importlib.metadata import version

        return version("gymnasium")
    except ImportError:
        return None


class _Reference:
    """A reference evaluation, kept in the cache the first time its result is read."""

    def __init__(self, job: Evaluation, cache: ReferenceCache | None = None, key: dict | None = None) -> None:
        self.job, self._cache, self._key = job, cache, key

    def ready(self) -> bool:
        return self.job.ready()

    def result(self) -> EvalResult:
        result = self.job.result()
        if self._key is not None:
            self._cache.store(self._key, result)
            self._key = None
        return result


def _references(cfg: DictConfig, expert, eval_env, background: BackgroundEvaluator | None, episodes: int
                ) -> tuple[_Reference, _Reference]:
    """The expert's and the random policy's evaluations on the first ``episodes`` evaluation seeds,
    from the cache where there.

    Those not cached are evaluated in the worker where the run has one, else here.
    """
    task, cache = cfg.env.name, ReferenceCache.default()

    def expert_eval() -> EvalResult:
        policy = make_expert(task, cfg.expert.kind, action_spec=expert.action_spec, action_key="action",
                             **expert_options(cfg.expert, seed=cfg.seed))
        return evaluate(policy, eval_env(episodes), task=task)

    def random_eval() -> EvalResult:
        return evaluate(UniformRandomPolicy(expert.action_spec, seed=cfg.seed), eval_env(episodes), task=task)

    references = []
    for which, compute in (("expert", expert_eval), ("random", random_eval)):
        key = reference_key(cfg, which, episodes)
        found = cache.lookup(key)
        if found is not None:
            references.append(_Reference(Evaluation.done(found)))
        elif background is not None:
            references.append(_Reference(background.submit_reference(which, compute, episodes=episodes), cache, key))
        else:
            references.append(_Reference(Evaluation(compute), cache, key))
    return references[0], references[1]


class _Fields:
    """A learner's evaluation, as the fields a run records (normalized by the references)."""

    def __init__(self, job: Evaluation, expert_ref: _Reference, random_ref: _Reference) -> None:
        self.job, self._refs, self._fields = job, (expert_ref, random_ref), None

    def ready(self) -> bool:
        """Whether :meth:`result` returns at once."""
        return self._fields is not None or (self.job.ready() and all(r.ready() for r in self._refs))

    def result(self) -> dict:
        """The evaluation's fields (waiting for, or taking over, the worker's job)."""
        if self._fields is None:
            result = self.job.result()
            expert_ref, random_ref = (r.result() for r in self._refs)
            self._fields = _eval_fields(result, expert_ref.return_mean, random_ref.return_mean)
        return self._fields


def _run(cfg: DictConfig, output_dir: Path, *, group: str | None, multirun: bool = False) -> dict:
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
    eval_kwargs = dict(task=task, tolerance=cfg.eval.tolerance)
    # The final evaluation's episodes, and the fewer of the evaluations along the run.
    final_n, round_n = int(cfg.eval.episodes), round_episodes(cfg)

    def eval_env(episodes: int = final_n):
        return envs.get(task, seed=cfg.eval.seed, num_envs=episodes)

    def evaluate_here(policy, interaction: str = "deterministic", episodes: int = final_n) -> EvalResult:
        return evaluate(policy, eval_env(episodes), expert=expert, interaction=interaction, **eval_kwargs)

    with contextlib.ExitStack() as stack:
        background = None
        # Started before anything else (the logger's threads): the worker is a copy of this process.
        if background_wanted(cfg.eval.background, multirun=multirun) and can_evaluate_in_background(None, expert):
            background = stack.enter_context(BackgroundEvaluator(cfg, evaluate_here=evaluate_here))
        logger = stack.enter_context(_run_logger(cfg, output_dir, group, resolved))
        if logger.run_id is not None and logger.run_id != RunDir(output_dir).wandb_run_id:
            atomic_write_json({"id": logger.run_id}, output_dir / WANDB_RUN_FILE)
        stack.enter_context(envs)
        ref_start = time.perf_counter()
        # Each evaluation is normalized by the references on its own seeds.
        refs = {n: _references(cfg, expert, eval_env, background, n) for n in dict.fromkeys((round_n, final_n))}
        ref_s = time.perf_counter() - ref_start

        def evaluate_learner(policy, interaction: str = "deterministic", *, final: bool = False) -> dict:
            n = final_n if final else round_n
            return _Fields(Evaluation(lambda: evaluate_here(policy, interaction, n)), *refs[n]).result()

        def evaluate_later(policy, *, final: bool = False) -> _Fields:
            n = final_n if final else round_n
            if background is not None and background.alive and can_evaluate_in_background(policy, expert):
                return _Fields(background.submit_learner(policy, episodes=n), *refs[n])
            return _Fields(Evaluation(lambda: evaluate_here(policy, episodes=n)), *refs[n])

        samples: list[dict] = []

        def sample_eval(policy) -> None:
            """The final evaluation with the learner sampling: in this process (it draws from torch's generator)."""
            eval_start = time.perf_counter()
            samples.append(evaluate_learner(policy, interaction="random", final=True))
            samples[-1]["eval_s"] = time.perf_counter() - eval_start

        # With a worker, the sampled evaluation runs as soon as the last round's learner is
        # handed over, beside the worker's last evaluations; it draws nothing in between.
        on_last_round = sample_eval if background is not None and cfg.eval.sample else None
        ctx = RunContext(cfg=cfg, env=env, expert=expert, logger=logger, output_dir=output_dir,
                         evaluate=evaluate_learner, envs=envs, evaluate_later=evaluate_later,
                         on_last_round=on_last_round)
        outcome = ALGORITHMS[cfg.algo.name](ctx)
        final = outcome.eval
        scores = (outcome.data or {}).get("reference_scores")
        if scores:  # the dataset's reference scores (Minari's): D4RL's normalized score, in percent
            final["dataset_normalized_score"] = dataset_normalized_score(final["return_mean"], scores)
        final_sample = None
        if cfg.eval.sample and outcome.policy is not None:
            if not samples:
                sample_eval(outcome.policy)
            final_sample = samples[-1]
            if scores:
                final_sample["dataset_normalized_score"] = dataset_normalized_score(final_sample["return_mean"],
                                                                                    scores)
            logger.log({f"eval/sample_{k}": v for k, v in final_sample.items()
                        if isinstance(v, (int, float)) and k != "eval_s"}, step=outcome.step)
        if outcome.rounds is None:  # algorithms in rounds logged each round's evaluation
            logger.log({f"eval/{k}": v for k, v in final.items() if isinstance(v, (int, float))},
                       step=outcome.step)
        expert_eval, random_eval = (ref.result() for ref in refs[final_n])
        times = {"total_s": time.perf_counter() - t0, "train_s": outcome.train_s, "collect_s": outcome.collect_s,
                 "reference_eval_s": ref_s, "background_evaluation": background is not None,
                 "evaluations_in_worker": 0 if background is None else background.done_in_worker}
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
