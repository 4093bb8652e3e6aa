"""One helper through which every metric of a run is logged.

:func:`make_logger` builds a TorchRL logger (:class:`~torchrl.record.loggers.WandbLogger`
or :class:`~torchrl.record.loggers.CSVLogger`) and wraps it in a :class:`MetricLogger`,
which enforces the metric namespaces and gives each namespace its own step axis.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from torchrl.record.loggers import CSVLogger, Logger, WandbLogger

from torchrl_il.loggers.wandb_reader import wait_for_wandb_run

LOGGER_KINDS = ("wandb", "csv", "none")
METRIC_NAMESPACES = ("train/", "eval/", "data/", "time/")
_STEP_KEYS = frozenset(prefix + "step" for prefix in METRIC_NAMESPACES)


def _step_key(name: str) -> str:
    """The per-namespace step entry of a metric, TorchRL's convention: ``train/step``."""
    return name.split("/", 1)[0] + "/step"


def _check_name(name: str) -> None:
    if not isinstance(name, str) or not name.startswith(METRIC_NAMESPACES):
        raise ValueError(
            f"Metric name {name!r} must start with one of {', '.join(METRIC_NAMESPACES)}"
        )
    if name in _STEP_KEYS:
        raise ValueError(
            f"Metric name {name!r} is reserved for the step passed to MetricLogger.log"
        )


class MetricLogger:
    """Logs namespaced metrics to a TorchRL logger, or nowhere.

    Every metric name starts with ``train/``, ``eval/``, ``data/`` or ``time/``.
    The ``step`` given to :meth:`log` is recorded, per namespace, as
    ``<namespace>/step`` and is the default x-axis of that namespace's charts
    in wandb, so namespaces can count different things (gradient steps,
    DAgger rounds) without wandb's global step having to be monotonic.

    Build one with :func:`make_logger` rather than directly.

    Args:
        logger: The TorchRL logger to write to, or ``None`` to log nothing
            (names are still checked).

    Example:
        >>> with MetricLogger(None) as logger:
        ...     logger.log({"train/loss": 0.25}, step=0)
    """

    def __init__(self, logger: Logger | None) -> None:
        self._logger = logger
        self._closed = False
        self._step_metrics: list[tuple[str, str]] = []
        self._logged: set[str] = set()
        # Metrics whose wandb x-axis is already set.
        self._defined: set[str] = set()

    @property
    def torchrl_logger(self) -> Logger | None:
        """The wrapped TorchRL logger, for TorchRL components that take one (``VideoRecorder``)."""
        return self._logger

    @property
    def run_id(self) -> str | None:
        """The wandb run's id (``None`` for the other loggers): a run started again passes it to
        :func:`make_logger` to continue the same wandb run."""
        if isinstance(self._logger, WandbLogger):
            return self._logger.experiment.id
        return None

    def log(self, metrics: Mapping[str, Any], step: int) -> None:
        """Logs scalar metrics at ``step``.

        Args:
            metrics: Metric name to value (a number or a one-element tensor).
                Names start with one of ``train/``, ``eval/``, ``data/``, ``time/``.
            step: The x-value of these metrics in their namespace.

        Raises:
            ValueError: If a name is not namespaced or is a reserved step name.
            RuntimeError: If the logger was closed.

        Example:
            >>> logger = MetricLogger(None)
            >>> logger.log({"train/loss": 0.25, "time/update_s": 0.01}, step=100)
        """
        for name in metrics:
            _check_name(name)
        self._check_open()
        self._logged.update(metrics)
        if isinstance(self._logger, WandbLogger):
            row = dict(metrics)
            row.update({_step_key(name): step for name in metrics})
            self._define_new(row)
            # The per-namespace step entries carry the x-axis; wandb's own
            # ``_step`` just counts rows.
            self._logger.log_metrics(row, override_global_step=True)
        elif self._logger is not None:
            self._logger.log_metrics(dict(metrics), step=step)

    def log_config(self, cfg: dict[str, Any]) -> None:
        """Records (or updates) the run configuration.

        Args:
            cfg: A plain, resolved configuration dict.

        Example:
            >>> MetricLogger(None).log_config({"algo": {"lr": 3e-4}})
        """
        self._check_open()
        if self._logger is not None:
            self._logger.log_hparams(cfg)

    def define_step_metric(self, name: str, *, metrics: str = "*") -> None:
        """Makes metric ``name`` the default x-axis of the metrics matching ``metrics``.

        For wandb this is ``define_metric(metric, step_metric=name)``; a row
        that lacks ``name`` is plotted at its last logged value. Call it before
        the first :meth:`log` of the metrics it applies to; a later call takes
        precedence over an earlier one. For csv and none it only checks names.

        Args:
            name: The metric to plot against, e.g. ``"data/expert_labels"``.
            metrics: A glob over metric names, e.g. ``"eval/*"``.

        Raises:
            ValueError: If ``name`` is not namespaced, or if a matching metric
                was already logged (its x-axis is fixed by then).

        Example:
            >>> logger = MetricLogger(None)
            >>> logger.define_step_metric("data/expert_labels", metrics="eval/*")
            >>> logger.log({"data/expert_labels": 1000, "eval/return": 412.0}, step=1)
        """
        _check_name(name)
        already_logged = sorted(
            logged
            for logged in self._logged
            if logged == name or fnmatch.fnmatchcase(logged, metrics)
        )
        if already_logged:
            raise ValueError(
                f"define_step_metric({name!r}, metrics={metrics!r}) must come before "
                f"logging {', '.join(already_logged)}"
            )
        self._check_open()
        self._step_metrics.append((metrics, name))
        if isinstance(self._logger, WandbLogger):
            experiment = self._logger.experiment
            experiment.define_metric(name)
            # Defined now, not at the first log of a matching metric: wandb
            # fills ``name`` into rows that lack it only if it already knew
            # ``name`` was a step metric when ``name`` itself was logged.
            experiment.define_metric(metrics, step_metric=name)
            self._defined.add(name)

    def close(self) -> None:
        """Finishes the run and waits until its files are complete; a second call does nothing."""
        if self._closed:
            return
        self._closed = True
        if self._logger is None:
            return
        self._logger.close()
        if isinstance(self._logger, WandbLogger):
            settings = self._logger.experiment.settings
            if settings.mode != "disabled":
                # wandb's service writes the run file after ``finish`` returns.
                wait_for_wandb_run(settings.sync_file)

    def __enter__(self) -> MetricLogger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("MetricLogger is closed")

    def _define_new(self, row: Mapping[str, Any]) -> None:
        experiment = self._logger.experiment
        for name in row.keys() - self._defined:
            if name in _STEP_KEYS:
                experiment.define_metric(name)
            else:
                experiment.define_metric(name, step_metric=self._step_metric_of(name))
            self._defined.add(name)

    def _step_metric_of(self, name: str) -> str:
        for pattern, step_metric in reversed(self._step_metrics):
            if fnmatch.fnmatchcase(name, pattern):
                return step_metric
        return _step_key(name)


def make_logger(
    kind: str,
    *,
    log_dir: str | Path,
    exp_name: str,
    project: str = "torchrl_il",
    group: str | None = None,
    tags: Sequence[str] = (),
    config: dict[str, Any] | None = None,
    mode: Literal["offline", "online", "disabled"] = "offline",
    run_id: str | None = None,
) -> MetricLogger:
    """Builds the :class:`MetricLogger` of one run.

    Args:
        kind: One of :data:`LOGGER_KINDS`: ``"wandb"``, ``"csv"`` or ``"none"``.
        log_dir: Where the run's files go: ``<log_dir>/wandb/offline-run-*/``
            for wandb, ``<log_dir>/<exp_name>/scalars/*.csv`` for csv.
        exp_name: The run's name.
        project: The wandb project.
        group: The wandb group, e.g. the experiment the run is a seed of.
        tags: The wandb tags.
        config: The resolved run configuration, a plain dict.
        mode: The wandb mode; ``"online"`` syncs to the server as the run goes.
        run_id: The wandb run id to continue (``resume="allow"``, TorchRL's default): a
            run started again after a stop or a preemption logs to the same wandb run,
            in a new offline folder of that id (``wandb sync`` both). ``None``: a new id.

    Returns:
        The logger; close it, or use it as a context manager.

    Raises:
        ValueError: If ``kind`` is not one of :data:`LOGGER_KINDS`.

    Example:
        >>> import tempfile
        >>> with make_logger("csv", log_dir=tempfile.mkdtemp(), exp_name="bc") as logger:
        ...     logger.log({"train/loss": 0.25}, step=0)
    """
    if kind == "none":
        return MetricLogger(None)
    if kind == "csv":
        metric_logger = MetricLogger(CSVLogger(exp_name, log_dir=str(log_dir)))
        if config:
            metric_logger.log_config(config)
        return metric_logger
    if kind == "wandb":
        # Imported here so that csv and none runs do not pay for importing wandb.
        import wandb

        settings = wandb.Settings(
            silent=True,
            # Capturing the terminal rewrites the user's stdout and stderr.
            console="off",
            # System metrics need a separate sampling process.
            x_disable_stats=True,
        )
        return MetricLogger(
            WandbLogger(
                exp_name,
                id=run_id,
                # ``mode`` is passed to wandb.init instead: TorchRL's
                # ``offline=True`` sets WANDB_MODE for the whole process.
                offline=False,
                save_dir=str(log_dir),
                project=project,
                group=group,
                tags=list(tags),
                config=dict(config or {}),
                mode=mode,
                # Without it wandb returns the run already active in this
                # process instead of starting a new one.
                reinit="create_new",
                # The run config is the resolved Hydra config, nothing else.
                log_env_packages=False,
                settings=settings,
            )
        )
    raise ValueError(f"Unknown logger kind {kind!r}; expected one of: {', '.join(LOGGER_KINDS)}")
