"""The round loop shared by the interactive algorithms: collect, aggregate, train, evaluate.

Every interactive algorithm (DAgger, DART, expert-gated DAgger, corrective BC, and
BC itself when it is run on the same budget) is one
:class:`~torchrl_il.collectors.LabellingStrategy`: what it does to gather round
``i``'s labelled transitions, given the round's
:class:`~torchrl_il.collectors.RoundContext`. The loop around it is the same for
all, so that they are compared on the same network, the same gradient steps per
round and the same evaluation:

1. the strategy gathers about ``algo.labels_per_round`` expert labels, in
   episodes cut to ``algo.episode_steps`` steps, on seeds of its own per round;
2. the transitions, tagged with their round, source and an episode id unique
   across rounds, are persisted (:class:`~torchrl_il.data.RoundStore`) and added
   to the one replay buffer the trainer samples from, ``D <- D u D_i``;
3. ``algo.steps_per_round`` gradient steps, from the previous weights
   (``algo.warm_start``) or from scratch;
4. the round's policy is saved (``interactive/policies/round_XXX.pt``) and handed
   over for evaluation, then the run state is committed: a run killed at any moment
   resumes from its last finished round and ends with the same dataset. A run asked
   to stop (SIGTERM, SIGUSR1: :func:`~torchrl_il.runs.stop_requested`) stops there,
   once the round is committed.

The evaluation of a round does not hold up the next one: where the run has a
worker process (:mod:`torchrl_il.evaluation.background`) it evaluates round ``i``
while round ``i + 1`` collects and trains, and each round's evaluation is logged
and recorded once it is known, in round order. A round committed before its
evaluation was known is evaluated again, from its saved policy, when the run
resumes.

The run folder records the run's identity (``identity.json``: task, expert,
algorithm, policy, seed, budget, ...); a resume under another identity, or with
fewer rounds than the folder holds, is refused.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import replace

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase

from torchrl_il import keys
from torchrl_il.algorithms.context import RunContext
from torchrl_il.algorithms.result import AlgorithmResult
from torchrl_il.collectors import LabellingStrategy, RoundContext
from torchrl_il.collectors.chunk_labels import chunk_length
from torchrl_il.collectors.rounds import TRAINER_STREAM
from torchrl_il.instantiate import ConfigError
from torchrl_il.data import RoundStore, spec_summary
from torchrl_il.data.sources import DEMONSTRATION, SOURCE_NAMES, tag_round
from torchrl_il.envs import episode_length
from torchrl_il.objectives import build_learner
from torchrl_il.runs import RunStopped, check_identity, run_identity, stop_requested
from torchrl_il.trainers import (
    BCTrainer,
    load_checkpoint,
    make_replay_buffer,
    on_host,
    resolve_device,
    resolve_lr_schedule,
    save_checkpoint,
)

__all__ = ["InteractiveRun", "run_interactive"]

log = logging.getLogger(__name__)

# Seeds of collected episodes: apart from the evaluation seeds (0..), distinct per
# run seed, round and batch within the round.
_SEED_PER_RUN = 1_000_000
_SEED_PER_ROUND = 10_000


class InteractiveRun:
    """The state of one interactive run: its config, its labelling strategy and its learner.

    Attributes:
        ctx: the run context (config, env, expert, logger, evaluation).
        collector: the labelling strategy.
        policy: the current learner, on ``device``.
        device: where the learner trains (``train.device``); it collects and is evaluated
            on the CPU (:meth:`acting`).
    """

    def __init__(self, ctx: RunContext, collector: LabellingStrategy) -> None:
        self.ctx = ctx
        self.cfg = ctx.cfg
        self.algo = ctx.cfg.algo
        self.collector = collector
        self.task = ctx.cfg.env.name
        self.action_spec = ctx.env.action_spec
        self.device = resolve_device(OmegaConf.select(ctx.cfg, "train.device", default="auto"))
        self.policy, self.loss = self.build_learner(0)
        self._host: tuple | None = None

    def acting(self):
        """The learner as it collects and is evaluated: on the CPU, with the trained weights.

        Where the learner trains on another device, one host copy per learner is kept and
        the weights are copied into it each time it is asked for (after each round's
        training), as TorchRL's collectors sync a trained policy's weights.
        """
        kept = self._host[1] if self._host is not None and self._host[0] is self.policy else None
        host = on_host(self.policy, kept)
        if host is not self.policy:
            self._host = (self.policy, host)
        return host

    def build_learner(self, round_index: int):
        """A fresh learner and its loss, initialized from the run seed and the round."""
        torch.manual_seed(self.cfg.seed * _SEED_PER_RUN + round_index)
        specs = dict(observation_spec=self.ctx.env.observation_spec[keys.OBSERVATION],
                     action_spec=self.action_spec)
        return build_learner(self.cfg, specs["observation_spec"], specs["action_spec"],
                             ensemble_size=self.collector.ensemble_size)

    @property
    def episode_steps(self) -> int:
        """Steps per collected episode: ``algo.episode_steps``, at most the round's labels and the task's episode."""
        return min(self.algo.episode_steps, self.algo.labels_per_round, episode_length(self.task))

    @property
    def episodes_per_round(self) -> int:
        """Episodes of ``episode_steps`` steps that make up ``labels_per_round``."""
        return max(1, self.algo.labels_per_round // self.episode_steps)

    def seed(self, round_index: int) -> int:
        """The round's seed (see :class:`~torchrl_il.collectors.RoundContext`)."""
        return self.cfg.data.seed + self.cfg.seed * _SEED_PER_RUN + round_index * _SEED_PER_ROUND

    def round_context(self, round_index: int) -> RoundContext:
        """What the labelling strategy needs to gather round ``round_index``."""
        return RoundContext(
            index=round_index, seed=self.seed(round_index), task=self.task, expert=self.ctx.expert,
            learner=self.acting(), action_spec=self.action_spec, labels=self.algo.labels_per_round,
            episode_steps=self.episode_steps, episodes=self.episodes_per_round,
            num_envs=self.cfg.env.num_envs, workers=self.algo.workers,
            collector=self.algo.get("collector", "multi_sync"), envs=self.ctx.envs,
            last=round_index == self.algo.rounds - 1,
        )


_TOTALS = ("expert_labels", "expert_queries", "env_steps", "episodes", "takeovers", "demo_episodes")


def _check_resumable(ctx: RunContext, state: dict | None) -> None:
    """Refuses a run folder of another run, or one with more finished rounds than asked for."""
    algo = ctx.cfg.algo
    check_identity(ctx.output_dir, run_identity(ctx.cfg), resuming=state is not None)
    if state is not None and int(state["round"]) > algo.rounds:
        raise ConfigError(
            f"run folder {ctx.output_dir} already holds {int(state['round'])} finished rounds and "
            f"algo.rounds={algo.rounds} asks for fewer; pass algo.rounds={int(state['round'])} or more, "
            "or use another run folder"
        )


def _add_counts(totals: dict, data, transitions: TensorDictBase) -> dict:
    """Adds a round's counts to the run's totals; returns the round's transitions per source."""
    sources = transitions.get(keys.SOURCE)
    for key in ("expert_labels", "expert_queries", "env_steps", "episodes", "takeovers"):
        totals[key] += getattr(data, "labels" if key == "expert_labels" else key)
    demo = transitions.get(keys.EPISODE)[sources == DEMONSTRATION]
    totals["demo_episodes"] += int(demo.unique().numel())
    return {SOURCE_NAMES[int(s)]: int((sources == s).sum()) for s in sources.unique()}


def _chunk_counts(run: InteractiveRun, totals: dict) -> dict:
    """A chunked learner's label counts: the visited states labelled and the expert actions computed.

    A learner of chunks of ``k`` actions is labelled with ``k`` expert actions per
    visited state where it drove (fewer at an episode's end); these are counted in
    ``"expert_queries"`` and reported again as ``"expert_actions"``, beside
    ``"labelled_states"`` (``"expert_labels"``), so that runs of chunked and unchunked
    learners compare at equal expert actions computed. A learner of single actions has
    neither: its expert actions are its ``"expert_queries"``.
    """
    if chunk_length(run.policy) == 1:
        return {}
    return {"labelled_states": totals["expert_labels"], "expert_actions": totals["expert_queries"]}


def _log_data(ctx: RunContext, r: int, totals: dict) -> None:
    ctx.logger.log({f"data/{k}": v for k, v in totals.items()} | {"data/round": r}, step=r)


def _log_eval(ctx: RunContext, record: dict) -> None:
    """Logs a round's evaluation, at the labels the run had gathered by then."""
    algo, evaluation, data = ctx.cfg.algo, record["eval"], record["data"]
    ctx.logger.log({f"eval/{k}": v for k, v in evaluation.items() if isinstance(v, (int, float))},
                   step=data["expert_labels"])
    log.info("%s round %d/%d: %d labels (%d total), normalized return %.3f", algo.name, record["round"] + 1,
             algo.rounds, data["round_labels"], data["expert_labels"], evaluation["normalized_return"])


class _Evaluations:
    """The rounds' evaluations handed over and not yet recorded, settled in round order."""

    def __init__(self, ctx: RunContext) -> None:
        self.ctx = ctx
        self.pending: list[tuple[dict, object]] = []

    def add(self, record: dict, later) -> None:
        self.pending.append((record, later))

    def settle(self, *, wait: bool = False) -> None:
        """Records (and logs) every evaluation known, in round order; with ``wait``, all of them.

        Waiting takes the last rounds first, so that this process evaluates what the
        worker has not started while the worker finishes the others.
        """
        if wait:
            for _, later in reversed(self.pending):
                later.result()
        while self.pending and self.pending[0][1].ready():
            record, later = self.pending.pop(0)
            record["eval"] = later.result()
            _log_eval(self.ctx, record)


def _round_policy(run: InteractiveRun, r: int):
    """Round ``r``'s learner, from the policy file it saved (a copy: the run's learner is not touched)."""
    policy = copy.deepcopy(run.acting())
    state, _ = load_checkpoint(run.ctx.output_dir / "interactive" / "policies" / f"round_{r:03d}.pt",
                               what="round policy", with_metadata=False)
    policy.load_state_dict(state)
    return policy


def _resume(run: InteractiveRun, store: RoundStore, state: dict, new_trainer) -> BCTrainer:
    """The trainer and strategy of a killed run, as its last committed round left them."""
    algo, start = run.algo, int(state["round"])
    if not algo.warm_start:
        run.policy, run.loss = run.build_learner(start - 1)
    trainer = new_trainer(store.aggregate(start))
    trainer.load_state_dict(state["trainer"])
    run.collector.load_state_dict(state["collector"])
    log.info("resuming %s from round %d of %d (%d expert labels so far)", algo.name, start,
             algo.rounds, int(state["totals"]["expert_labels"]))
    return trainer


def run_interactive(ctx: RunContext, collector: LabellingStrategy) -> AlgorithmResult:
    """Runs ``algo.rounds`` rounds of the labelling strategy ``collector``; resumes a killed run where it stopped.

    Returns:
        The algorithm outcome: the last round's evaluation, cumulative data counts,
        the per-round records (``"rounds"``), timings and the gradient step.
    """
    cfg, algo = ctx.cfg, ctx.cfg.algo
    if algo.rounds < 1:
        raise ConfigError(f"algo.rounds must be at least 1 for algo={algo.name}, got {algo.rounds}")
    run = InteractiveRun(ctx, collector)
    root = ctx.output_dir / "interactive"
    with RoundStore(root, metadata={"task": run.task, "expert": cfg.expert.kind,
                                    "algo": algo.name, "specs": spec_summary(ctx.env)}) as store:
        # HG-DAgger may overshoot a round's labels by at most one batch of episodes.
        capacity = algo.rounds * (algo.labels_per_round + run.episodes_per_round * run.episode_steps)

        def new_trainer(data: TensorDictBase) -> BCTrainer:
            # One buffer for the whole run, D <- D u D_i: room for every round's labels.
            buffer = make_replay_buffer(data, run.loss, batch_size=cfg.train.batch_size,
                                        room=capacity - data.shape[0], storage_dir=root / "buffer")
            return BCTrainer(run.loss, buffer, lr=cfg.train.lr, logger=ctx.logger, compile=cfg.train.compile,
                             matmul_precision=cfg.train.matmul_precision, grad_clip=cfg.train.grad_clip,
                             lr_schedule=resolve_lr_schedule(cfg.train.lr_schedule, rounds=True),
                             lr_final=cfg.train.lr_final,
                             progress=cfg.train.progress, device=run.device)

        state = store.load_state()
        _check_resumable(ctx, state)
        records: list[dict] = list(state["records"]) if state is not None else []
        totals = dict(state["totals"]) if state is not None else dict.fromkeys(_TOTALS, 0)
        collect_s, train_s = (float(state["collect_s"]), float(state["train_s"])) if state is not None else (0.0, 0.0)
        start, trainer = (0, None) if state is None else (int(state["round"]), _resume(run, store, state, new_trainer))
        evaluations = _Evaluations(ctx)
        for record in records:  # rounds committed before their evaluation was known
            if record["eval"] is None:
                evaluations.add(record, ctx.evaluate_soon(_round_policy(run, record["round"]),
                                                          final=record["round"] == algo.rounds - 1))
        committed: dict = {}
        for r in range(start, algo.rounds):
            t0 = time.perf_counter()
            context = run.round_context(r)
            data = collector.collect(context)
            transitions = tag_round(data.transitions, r, totals["episodes"])
            store.write_round(r, transitions)
            collect_s += time.perf_counter() - t0
            evaluations.settle()
            t1 = time.perf_counter()
            if trainer is not None and algo.warm_start:
                if transitions.shape[0]:
                    trainer.extend(transitions)
                if algo.refit_normalizers:
                    trainer.refit_normalizers()
            else:
                if trainer is not None:
                    run.policy, run.loss = run.build_learner(r)
                trainer = new_trainer(store.aggregate(r + 1))
            trainer.generator = torch.Generator().manual_seed(run.seed(r) + TRAINER_STREAM)
            trainer.train(algo.steps_per_round)
            acting = run.acting()  # the trained weights, on the CPU
            collector.after_training(replace(context, learner=acting), data)
            train_s += time.perf_counter() - t1
            # Each round's learner, for analyses across rounds (a plain state dict).
            save_checkpoint(root / "policies" / f"round_{r:03d}.pt", acting.state_dict())
            # The last round's evaluation is the run's final one, on all the evaluation episodes.
            later = ctx.evaluate_soon(acting, final=r == algo.rounds - 1)
            sources = _add_counts(totals, data, transitions)
            record = {"round": r, "eval": None, "data": {**totals, **_chunk_counts(run, totals),
                                                         "round_labels": data.labels, "sources": sources},
                      **{k: float(v) for k, v in data.info.items()}, "gradient_steps": trainer.step}
            records.append(record)
            evaluations.add(record, later)
            _log_data(ctx, r, totals)
            evaluations.settle()
            committed = {"round": r + 1, "records": records, "totals": totals, "trainer": trainer.state_dict(),
                         "collector": collector.state_dict(), "collect_s": collect_s, "train_s": train_s}
            store.commit(committed)
            if r + 1 < algo.rounds and stop_requested() is not None:  # the committed round is the safe point
                raise RunStopped(stop_requested(), f"round {r + 1} of {algo.rounds}, state {root / 'state.pt'}")
        if ctx.on_last_round is not None and start < algo.rounds:
            ctx.on_last_round(run.acting())
        trainer.save(ctx.output_dir / "checkpoint.pt")
        if evaluations.pending:
            evaluations.settle(wait=True)
            store.commit(committed or {**state, "records": records})
        data = {key: totals[key] for key in ("demo_episodes", "expert_labels", "expert_queries", "env_steps",
                                            "takeovers")} | {"transitions": len(trainer.buffer)}
        data |= _chunk_counts(run, totals)
        return AlgorithmResult(eval=dict(records[-1]["eval"]), data=data, policy=run.acting(), train_s=train_s,
                               collect_s=collect_s, step=trainer.step, rounds=records)
