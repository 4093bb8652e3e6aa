"""Evaluations on a spare core: a worker process evaluates while the run trains.

A run in rounds evaluates its learner after every round, on the same seeds, and
nothing it does next depends on that evaluation: the next round's collection and
training only read the learner's weights. So the evaluation can run beside them,
on the machine's second core, in a worker process (:class:`BackgroundEvaluator`).

The results are the same, bit for bit, as evaluating in the run's process:

- the worker builds the run's environment batch, expert and learner from the
  run's config (the same builders), loads the weights the learner had when it was
  handed over, and runs :func:`~torchrl_il.evaluation.evaluate` with the run's
  torch threads and matmul precision;
- only evaluations that draw no random numbers go there: a learner whose
  deterministic action is a plain function of its observation (the heads of
  :func:`~torchrl_il.policies.mode_function.deterministic_action_fn`, and
  ensembles of them), labelled by an expert that holds no generator
  (:func:`can_evaluate_in_background`). Any other evaluation would share the run's
  random streams, and stays in the run's process;
- a job the worker has not started when the run needs it, the run evaluates
  itself (from a copy of the learner taken at hand-over), so the two processes
  share the work at the end of a run; a job the worker fails (or a worker that
  died) is evaluated in the run's process too, which gives the same result or
  raises the same error as it always did.

Whether a run uses a worker is ``eval.background`` (:func:`background_wanted`):
``auto`` uses one for a single run on a machine with a spare core, not for the
jobs of a multirun (the launcher already fills the cores); ``always`` and
``never`` force it.
"""

from __future__ import annotations

import copy
import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase
from torch import nn

from torchrl_il import keys
from torchrl_il.envs import EnvPool, make_env
from torchrl_il.evaluation.evaluate import EvalResult, evaluate
from torchrl_il.experts import Expert, ScriptedExpert, expert_options, make_expert
from torchrl_il.experts.learned import LearnedExpert
from torchrl_il.objectives import build_learner
from torchrl_il.objectives.learner import ensemble_size_of
from torchrl_il.policies import EnsemblePolicy, UniformRandomPolicy
from torchrl_il.policies.mode_function import deterministic_action_fn
from torchrl_il.runs import held_lock_fds

__all__ = ["BACKGROUND_CHOICES", "BackgroundEvaluator", "Evaluation", "background_wanted", "can_evaluate_in_background",
           "can_fork"]

log = logging.getLogger(__name__)

#: The values of ``eval.background``.
BACKGROUND_CHOICES = ("auto", "always", "never")


def can_fork() -> bool:
    """Whether a worker can be a copy of this process: Linux, one Python thread, one torch thread.

    A copy made while other threads run (a logger's, a test runner's) could inherit
    their locks held; one made after torch ran its intra-op thread pool could hang in
    it. One thread of each is the safe case.
    """
    return sys.platform.startswith("linux") and threading.active_count() == 1 and torch.get_num_threads() == 1


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def background_wanted(setting: str, *, multirun: bool) -> bool:
    """Whether a run evaluates in a worker process, from ``eval.background``.

    ``auto``: for a run alone (not a job of a multirun), on a machine with a core
    beyond the run's torch threads, when the worker can be forked (:func:`can_fork`);
    ``always``: whenever asked (a fresh interpreter where it cannot be forked);
    ``never``: evaluations run in the run's process.
    """
    if setting not in BACKGROUND_CHOICES:
        raise ValueError(f"eval.background must be one of {', '.join(BACKGROUND_CHOICES)}, got {setting!r}")
    if setting != "auto":
        return setting == "always"
    return not multirun and _cores() > torch.get_num_threads() and can_fork()


def _holds_generator(module: nn.Module) -> bool:
    """Whether ``module``, a submodule of it, or an object they hold draws from its own generator."""
    for sub in module.modules():
        for value in vars(sub).values():
            if isinstance(value, torch.Generator):
                return True
            if not isinstance(value, (nn.Module, torch.Tensor, dict)) and hasattr(value, "__dict__"):
                if any(isinstance(v, torch.Generator) for v in vars(value).values()):
                    return True
    return False


def _acts_without_draws(policy: TensorDictModuleBase) -> bool:
    if any(isinstance(m, nn.modules.dropout._DropoutNd) for m in policy.modules()):
        return False
    if isinstance(policy, EnsemblePolicy):
        return all(deterministic_action_fn(m) is not None for m in policy.members)
    return deterministic_action_fn(policy) is not None


def can_evaluate_in_background(policy: TensorDictModuleBase | None, expert: Expert | None, *,
                               interaction: str = "deterministic") -> bool:
    """Whether evaluating ``policy`` (labelled by ``expert``) draws no random number.

    Such an evaluation gives the same result in any process that has the same
    weights, and leaves the run's random streams as they were. ``policy=None`` asks
    about the expert alone.

    Example:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_il.experts import make_expert
        >>> from torchrl_il.policies import make_deterministic_policy, make_gaussian_policy
        >>> spec = Bounded(-1, 1, shape=(1,))
        >>> expert = make_expert("cartpole_swingup", action_spec=spec)
        >>> can_evaluate_in_background(make_deterministic_policy(Unbounded(shape=(5,)), spec), expert)
        True
        >>> can_evaluate_in_background(make_gaussian_policy(Unbounded(shape=(5,)), spec), expert,
        ...                            interaction="random")
        False
    """
    if interaction != "deterministic" or (policy is not None and not _acts_without_draws(policy)):
        return False
    return expert is None or (isinstance(expert, (ScriptedExpert, LearnedExpert)) and not _holds_generator(expert))


def _members(policy: TensorDictModuleBase) -> int:
    return len(policy.members) if isinstance(policy, EnsemblePolicy) else 1


class Evaluation:
    """One evaluation, done now, in the worker, or in the run's process when it is needed.

    :meth:`result` returns its :class:`EvalResult`, waiting for the worker, or
    evaluating in this process if the worker has not started it (or failed it).
    """

    def __init__(self, compute: Callable[[], EvalResult], request: dict | None = None,
                 owner: BackgroundEvaluator | None = None) -> None:
        self._compute = compute
        self.request = request
        self._owner = owner
        self._done = threading.Event()
        self._result: EvalResult | None = None
        self._error: str | None = None
        self.where = "pending"
        if owner is None:
            self._finish_here()

    @classmethod
    def done(cls, result: EvalResult) -> Evaluation:
        """An evaluation whose result is known (a cache hit)."""
        return cls(lambda: result)

    def ready(self) -> bool:
        """Whether :meth:`result` returns without evaluating or waiting."""
        return self._done.is_set() and self._error is None

    def _finish_here(self) -> None:
        self._result, self._error = self._compute(), None
        self.where = "here"
        self._done.set()

    def _finish(self, result: EvalResult | None, error: str | None) -> None:
        self._result, self._error = result, error
        self.where = "worker"
        self._done.set()

    def result(self) -> EvalResult:
        """The result: the worker's, or evaluated here if the worker has not started it or failed it."""
        start = time.perf_counter()
        if self._owner is not None and self._owner.take(self):
            self._finish_here()
            log.debug("job %d (%s) taken and evaluated here in %.2f s", self.request["id"], self.request["what"],
                      time.perf_counter() - start)
        if not self._done.is_set():
            self._done.wait()
            log.debug("waited %.2f s for job %d (%s)", time.perf_counter() - start, self.request["id"],
                      self.request["what"])
        if self._error is not None:
            log.debug("background evaluation failed (%s); evaluating in the run's process", self._error)
            self._finish_here()
        self._compute = None  # the learner's copy is no longer needed
        return self._result


def _state_arrays(policy: nn.Module) -> dict[str, np.ndarray]:
    """The weights to hand over: plain arrays (no tensor shared between the processes)."""
    return {name: tensor.detach().cpu().numpy().copy() for name, tensor in policy.state_dict().items()}


class BackgroundEvaluator:
    """A worker process that evaluates a run's learners, expert and random policy beside the run.

    One job runs in the worker at a time, fed by a thread of this process; the others
    wait in a queue, from which :meth:`Evaluation.result` takes a job to evaluate in
    this process when the run needs it before the worker got to it.

    Args:
        cfg: the run's config (the worker builds the task, expert and learner from it).
        evaluate_here: ``evaluate_here(policy, interaction, episodes) -> EvalResult``: the
            run's own evaluation of a learner, for jobs done in this process.
        start_method: ``fork`` (no start-up: the worker is a copy of this process) or
            ``spawn`` (a fresh interpreter, a few seconds of imports); ``None``: ``fork``
            where :func:`can_fork` holds.

    """

    def __init__(self, cfg: DictConfig, *, evaluate_here: Callable | None,
                 start_method: str | None = None) -> None:
        if start_method is None:
            start_method = "fork" if can_fork() else "spawn"
        context = multiprocessing.get_context(start_method)
        self.start_method = start_method
        self._evaluate_here = evaluate_here
        self._final_episodes = int(cfg.eval.episodes)
        self._conn, child = context.Pipe()
        settings = {"cfg": OmegaConf.to_container(cfg, resolve=True), "threads": torch.get_num_threads()}
        # A forked worker closes what it inherited and must not keep: this end of the pipe
        # (or it would never see the run end) and the run folder's lock.
        forked = start_method == "fork"
        inherited = (self._conn, held_lock_fds()) if forked else (None, [])
        self._process = context.Process(target=_serve, args=(child, settings, *inherited), daemon=True,
                                        name="torchrl_il-evaluation")
        self._process.start()
        child.close()
        self._cond = threading.Condition()
        self._queue: deque[Evaluation] = deque()
        self._closing = False
        self._busy = False
        self.alive = True
        #: evaluations the worker returned.
        self.done_in_worker = 0
        self._next_id = 0
        self._pump = threading.Thread(target=self._feed, name="torchrl_il-evaluation-feed", daemon=True)
        self._pump.start()

    def __enter__(self) -> BackgroundEvaluator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _submit(self, request: dict, compute: Callable[[], EvalResult]) -> Evaluation:
        request = {**request, "id": self._next_id}
        self._next_id += 1
        with self._cond:
            if not self.alive:
                return Evaluation(compute)
            job = Evaluation(compute, request, owner=self)
            self._queue.append(job)
            self._cond.notify()
        return job

    def submit_learner(self, policy: TensorDictModuleBase, *, interaction: str = "deterministic",
                       episodes: int | None = None) -> Evaluation:
        """Hands over the learner's evaluation on ``episodes`` episodes (by default the final
        evaluation's) as it is now (its weights are copied)."""
        episodes = self._final_episodes if episodes is None else int(episodes)
        snapshot = copy.deepcopy(policy)
        request = {"what": "learner", "state": _state_arrays(policy), "members": _members(policy),
                   "signature": repr(policy), "interaction": interaction, "episodes": episodes,
                   "matmul_precision": torch.get_float32_matmul_precision()}
        return self._submit(request, lambda: self._evaluate_here(snapshot, interaction, episodes))

    def submit_reference(self, which: str, compute: Callable[[], EvalResult], *,
                         episodes: int | None = None) -> Evaluation:
        """Hands over the expert's (``"expert"``) or the random policy's (``"random"``) reference
        evaluation on ``episodes`` episodes (by default the final evaluation's)."""
        episodes = self._final_episodes if episodes is None else int(episodes)
        return self._submit({"what": which, "episodes": episodes,
                             "matmul_precision": torch.get_float32_matmul_precision()}, compute)

    def take(self, job: Evaluation) -> bool:
        """Removes ``job`` from the queue if the worker has not started it; ``True`` if it was removed."""
        with self._cond:
            try:
                self._queue.remove(job)
            except ValueError:
                return False
            return True

    def _feed(self) -> None:
        """The feeding thread: sends the next queued job, waits for its result, and so on."""
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                job = self._queue.popleft()
                self._busy = True
            sent = time.perf_counter()
            try:
                self._conn.send(job.request)
                reply_id, status, payload = self._conn.recv()
            except (EOFError, OSError) as err:
                self._died(job, f"the evaluation worker stopped ({type(err).__name__})")
                return
            with self._cond:
                self._busy = False
            if reply_id != job.request["id"]:
                self._died(job, "the evaluation worker answered out of order")
                return
            log.debug("job %d (%s) took %.2f s in the worker: %s", reply_id, job.request["what"],
                      time.perf_counter() - sent, status)
            if status == "ok":
                self.done_in_worker += 1
                job._finish(EvalResult(**payload), None)
            else:
                job._finish(None, payload)

    def _died(self, job: Evaluation, why: str) -> None:
        """Every job left is evaluated in the run's process from now on."""
        with self._cond:
            self.alive = False
            left = list(self._queue)
            self._queue.clear()
        for pending in [job, *left]:
            pending._finish(None, why)

    def close(self) -> None:
        """Stops the worker (at once, if it is evaluating); jobs still queued are evaluated in this process
        when their result is asked for."""
        with self._cond:
            self._closing = True
            left = list(self._queue)
            self._queue.clear()
            busy = self._busy
            self._cond.notify()
        for job in left:
            job._owner = None
            job._finish(None, "the evaluation worker was closed")
        if busy:  # a job nobody waits for any more (the run ended, or failed)
            self._process.terminate()
        self._pump.join(timeout=30)
        if self._process.is_alive():
            try:
                self._conn.send(None)
            except (OSError, ValueError):
                pass
        self._conn.close()
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join()


def _stop_with_parent() -> None:
    """Linux: the kernel kills this process when the run's process dies (even by ``SIGKILL``)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def _serve(conn, settings: dict[str, Any], parent_end=None, locks: list[int] = ()) -> None:
    """The worker: builds the run's pieces, then answers evaluation requests until told to stop.

    A forked worker closes the run's end of the pipe (``parent_end``) and points the
    run's lock descriptors (``locks``) at ``/dev/null``: the numbers stay taken, so
    nothing reuses them, and the lock no longer counts this process as a holder.
    """
    parent = os.getppid()
    _stop_with_parent()
    if os.getppid() != parent:  # the run died before the line above
        return
    if parent_end is not None:
        parent_end.close()
    for fd in locks:
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, fd)
        os.close(null)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run's process handles an interrupt and stops this one
    # The run's process acts on a stop request (runs.STOP_SIGNALS) and stops this one; terminate() still ends it.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGUSR1, signal.SIG_IGN)
    signal.signal(signal.SIGUSR2, signal.SIG_IGN)
    torch.set_num_threads(settings["threads"])
    cfg = OmegaConf.create(settings["cfg"])
    task = cfg.env.name
    pieces: dict[str, Any] = {}
    envs = EnvPool()

    def eval_env(episodes: int):
        return envs.get(task, seed=cfg.eval.seed, num_envs=episodes)

    def setup() -> None:
        env = make_env(task, seed=cfg.seed)
        pieces["specs"] = (env.observation_spec[keys.OBSERVATION], env.action_spec)
        pieces["expert"] = make_expert(task, cfg.expert.kind, action_spec=env.action_spec,
                                       **expert_options(cfg.expert, seed=cfg.seed))
        env.close()

    def learner(request: dict) -> TensorDictModuleBase:
        members = request["members"]
        if members not in pieces:
            pieces[members] = build_learner(cfg, *pieces["specs"], ensemble_size=members)[0]
        policy = pieces[members]
        if repr(policy) != request["signature"]:
            raise ValueError("the worker's learner is not the run's")
        policy.load_state_dict({name: torch.from_numpy(array) for name, array in request["state"].items()})
        return policy

    def answer(request: dict) -> EvalResult:
        torch.set_float32_matmul_precision(request["matmul_precision"])
        expert, action_spec = pieces["expert"], pieces["specs"][1]
        env = eval_env(request["episodes"])
        if request["what"] == "expert":
            policy = make_expert(task, cfg.expert.kind, action_spec=action_spec, action_key=keys.ACTION,
                                 **expert_options(cfg.expert, seed=cfg.seed))
            return evaluate(policy, env, task=task)
        if request["what"] == "random":
            return evaluate(UniformRandomPolicy(action_spec, seed=cfg.seed), env, task=task)
        return evaluate(learner(request), env, task=task, expert=expert, tolerance=cfg.eval.tolerance,
                        interaction=request["interaction"])

    try:
        # Ready before the first request (the run is still collecting its first round):
        # the task, the expert, the evaluation batch and the learner the config names.
        setup()
        for episodes in {int(cfg.eval.episodes), min(int(cfg.eval.round_episodes), int(cfg.eval.episodes))}:
            eval_env(episodes)
        members = ensemble_size_of(cfg)
        pieces[members] = build_learner(cfg, *pieces["specs"], ensemble_size=members)[0]
        while True:
            try:
                request = conn.recv()
            except (EOFError, OSError):
                return
            if request is None:
                return
            try:
                reply = (request["id"], "ok", asdict(answer(request)))
            except Exception as err:  # the run's process evaluates the job itself and meets the error there
                reply = (request["id"], "error", f"{type(err).__name__}: {err}")
            conn.send(reply)
    finally:
        envs.close()
        conn.close()
