"""Bad inputs a user can give, run against the real entry points and classified.

Each :class:`Case` prepares a fresh temporary folder (a damaged copy of a tiny
dataset, a payload pickle, a regular file where a folder should be, a finished
run to resume with another identity), runs ``scripts/train.py`` or
``scripts/collect_demos.py`` there as a user would, and :func:`classify` names
the outcome from the exit status, the output and the folder:

- ``refused``: a non-zero exit whose last line on stderr names the cause;
- ``hydra``: Hydra's own composition error (no traceback), naming the cause;
- ``proceeded``: exit 0 where running on is right (saying so where it must);
- ``unclear``: refused, but the line does not name the cause;
- ``half_written``: refused or finished, but a refused run left ``results.json``,
  a damaged file was changed on disk, or a checkpoint holds non-finite weights;
- ``traceback``: a Python traceback in the output;
- ``silent``: exit 0 where a refusal (or a warning) was expected;
- ``payload``: the marker file a planted pickle creates appeared;
- ``skipped``: the case cannot be staged here (a permission case, as root without ``setpriv``).

``scripts/reliability.py`` runs every case and writes ``docs/reliability.md``;
``tests/scripts/test_bad_inputs.py`` runs the cheap ones.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "CASES",
    "GOOD_OUTCOMES",
    "GROUPS",
    "OUTCOMES",
    "Case",
    "CaseResult",
    "Fixtures",
    "Workspace",
    "cheap_cases",
    "classify",
    "render_markdown",
    "run_case",
    "run_cases",
    "summarize",
]

ROOT = Path(__file__).resolve().parents[2]
WEIGHTS = ROOT / "torchrl_il" / "experts" / "weights"
#: the user a permission case runs as when the harness runs as root, and how it is run
NOBODY = 65534
UNPRIVILEGED = ("setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups")
OUTCOMES = ("refused", "hydra", "proceeded", "unclear", "half_written", "traceback", "silent", "payload",
            "skipped")
GOOD_OUTCOMES = ("refused", "hydra", "proceeded")
GROUPS = ("Config", "Data", "Checkpoints and experts", "Filesystem and concurrency", "Resume")
# The budget every training case runs on: a few gradient steps, one evaluation episode.
TRAIN_ARGS = ("env=cartpole_balance", "logger=none", "train.steps=5", "eval.episodes=1", "data.num_demos=1",
              "data.val_episodes=1", "train.progress=false", "eval.sample=false")
COLLECT_ARGS = ("env=cartpole_balance", "episodes=2")
DAGGER_ARGS = ("algo=dagger", "algo.rounds=2", "algo.labels_per_round=100", "algo.episode_steps=50",
               "algo.steps_per_round=5", "env.num_envs=2", "policy.num_cells=[32,32]")
HYDRA_MARK = "HYDRA_FULL_ERROR=1"
TRACEBACK_MARK = "Traceback (most recent call last)"
# Hydra's log lines start with "[time][logger][LEVEL] - ".
_LOG_PREFIX = re.compile(r"^\[[^\]]*\]\[[^\]]*\]\[(\w+)\] - ")


class _Payload:
    """Unpickling this object opens (creates) the marker file: code taken from a file ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@dataclass(frozen=True)
class Case:
    """One bad input.

    Args:
        group: the table it belongs to (one of :data:`GROUPS`).
        name: what is wrong, in a few words.
        script: ``"train.py"`` or ``"collect_demos.py"``.
        args: the case's own overrides; ``{root}``, ``{run}``, ``{data}``, ``{weights}``
            are replaced by the case folder, its run folder, its dataset and the shipped
            experts' folder.
        fragments: the refusal line must contain one of these (case-insensitive).
        accept: the outcomes that count as handled.
        notice: for ``proceeded``, the output must contain one of these.
        setup: prepares the case folder.
        cheap: refused before any training or collection (a few seconds).
        unchanged: folders (relative to the case folder) whose files must not change.
        check: extra checks of the folder after the run; returns the problems found.
        first: a run started before the case's own, in the same folder (concurrency);
            ``first_ready`` is a path (relative to the case folder) or, prefixed by
            ``"stderr:"``, a text of its output that says it is running.
        needs_permissions: the case needs file permissions to bind (not root).
        base_args: the budget placed before ``args``.
    """

    group: str
    name: str
    script: str
    args: tuple[str, ...]
    fragments: tuple[str, ...] = ()
    accept: tuple[str, ...] = ("refused",)
    notice: tuple[str, ...] = ()
    setup: Callable[[Workspace], None] | None = None
    cheap: bool = False
    unchanged: tuple[str, ...] = ()
    check: Callable[[Workspace], list[str]] | None = None
    first: tuple[str, ...] | None = None
    first_ready: str = ""
    needs_permissions: bool = False
    base_args: tuple[str, ...] | None = None

    @property
    def id(self) -> str:
        return f"{self.group}: {self.name}"

    def budget(self) -> tuple[str, ...]:
        if self.base_args is not None:
            return self.base_args
        return TRAIN_ARGS if self.script == "train.py" else COLLECT_ARGS

    def command(self) -> str:
        """The command as the docs show it: the case's own overrides, the folder as ``TMP``."""
        shown = [a.format(root="TMP", run="TMP/run", data="TMP/data", weights="torchrl_il/experts/weights")
                 for a in self.args]
        return " ".join([f"scripts/{self.script}", *shown])


@dataclass
class CaseResult:
    """What running a case gave: the outcome, the line the user saw, and the problems found."""

    case: Case
    outcome: str
    message: str
    returncode: int | None = None
    seconds: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.outcome in self.case.accept


def _lines(text: str) -> list[str]:
    return [line.strip() for line in text.replace("\r", "\n").split("\n") if line.strip()]


def _contains(text: str, fragments: Iterable[str]) -> bool:
    low = text.lower()
    return any(f.lower() in low for f in fragments)


def classify(case: Case, returncode: int | None, stdout: str, stderr: str, *, payload_ran: bool = False,
             problems: Sequence[str] = (), fragments: Sequence[str] | None = None) -> tuple[str, str]:
    """Names the outcome of a case and the line the user saw.

    Args:
        case: the case.
        returncode: the exit status (``None`` when it timed out).
        stdout, stderr: the process's output.
        payload_ran: the payload's marker file exists.
        problems: what the checks of the folder found (half-written or changed files).
        fragments: the fragments with the case folder filled in (``case.fragments`` if not given).

    Returns:
        ``(outcome, message)``, ``outcome`` one of :data:`OUTCOMES`.
    """
    fragments = case.fragments if fragments is None else tuple(fragments)
    output = f"{stdout}\n{stderr}"
    err_lines = _lines(stderr)
    last = err_lines[-1] if err_lines else ""
    if payload_ran:
        return "payload", last or "the payload's marker file appeared"
    if TRACEBACK_MARK in output:
        exc = [line for line in err_lines if not line.startswith(("File ", "^", "~"))]
        return "traceback", exc[-1] if exc else last
    if returncode is None:
        return "unclear", "timed out"
    if problems:
        return "half_written", f"{last} [{'; '.join(problems)}]" if last else "; ".join(problems)
    if returncode == 0:
        if "proceeded" not in case.accept:
            return "silent", _lines(output)[-1] if _lines(output) else ""
        if case.notice and not _contains(output, case.notice):
            return "silent", "no line says " + " or ".join(repr(n) for n in case.notice)
        said = [_LOG_PREFIX.sub("", line) for line in _lines(output) if case.notice and _contains(line, case.notice)]
        return "proceeded", said[0] if said else "finished (exit 0), nothing from the file ran"
    if returncode < 0:
        return "unclear", f"killed by signal {-returncode}"
    if HYDRA_MARK in stderr:
        shown = [line for line in err_lines if HYDRA_MARK not in line]
        named = [line for line in shown if _contains(line, fragments)]
        if named:
            return "hydra", named[0]
        return "unclear", shown[0] if shown else last
    if fragments and _contains(last, fragments):
        return "refused", last
    return "unclear", last


class Fixtures:
    """The things cases copy from, made once each (thread-safe): a dataset, a BC run, a DAgger run.

    Args:
        cache: a folder to make them in.
        root: the repository (its ``scripts/``).
    """

    def __init__(self, cache: str | Path, *, root: str | Path = ROOT) -> None:
        self.cache = Path(cache)
        self.root = Path(root)
        self._locks = {name: threading.Lock() for name in ("dataset", "bc_run", "dagger_run")}

    def script(self, name: str, *args: str, cwd: Path, timeout: float = 300,
               unprivileged: bool = False) -> subprocess.CompletedProcess:
        """Runs a script of the repository; ``unprivileged``: as the user ``nobody`` (from root)."""
        env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
        env.update(OMP_NUM_THREADS="1", WANDB_MODE="offline", WANDB_SILENT="true")
        command = [sys.executable, str(self.root / "scripts" / name), *args]
        if unprivileged:
            # File permissions do not bind root: the case runs as nobody, at home in its case folder.
            command = [*UNPRIVILEGED, *command]
            env.update(HOME=str(cwd), MPLCONFIGDIR=str(cwd / ".matplotlib"))
        return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)

    def _make(self, name: str, script: str, args: Sequence[str]) -> Path:
        path = self.cache / name
        with self._locks[name]:
            if not path.exists():
                self.cache.mkdir(parents=True, exist_ok=True)
                work = Path(tempfile.mkdtemp(prefix=f"{name}.", dir=self.cache))
                out = work / name
                proc = self.script(script, *_merge([a.format(out=out, work=work) for a in args]), cwd=work)
                if proc.returncode != 0:
                    raise RuntimeError(f"making the {name} fixture failed: {proc.stderr[-2000:]}")
                out.rename(path)
                shutil.rmtree(work, ignore_errors=True)
        return path

    def dataset(self) -> Path:
        """A clean two-episode cartpole_balance dataset, as ``collect_demos.py`` writes it."""
        return self._make("dataset", "collect_demos.py", (*COLLECT_ARGS, "out={out}", "hydra.run.dir={work}/hydra"))

    def bc_run(self) -> Path:
        """A finished BC run folder (its ``checkpoint.pt``)."""
        return self._make("bc_run", "train.py", (*TRAIN_ARGS, "hydra.run.dir={out}"))

    def dagger_run(self) -> Path:
        """A finished two-round DAgger run folder on cartpole_balance, seed 0."""
        return self._make("dagger_run", "train.py", (*TRAIN_ARGS, *DAGGER_ARGS, "hydra.run.dir={out}"))


@dataclass
class Workspace:
    """The fresh folder of one case, and helpers that stage its files."""

    root: Path
    fixtures: Fixtures

    @property
    def run(self) -> Path:
        return self.root / "run"

    @property
    def data(self) -> Path:
        return self.root / "data"

    @property
    def marker(self) -> Path:
        return self.root / "payload_ran"

    def fill(self, text: str) -> str:
        return text.format(root=self.root, run=self.run, data=self.data, weights=WEIGHTS)

    def dataset(self) -> Path:
        """Copies the clean dataset to ``data/``."""
        shutil.copytree(self.fixtures.dataset(), self.data)
        return self.data

    def tensor_file(self, key: str) -> Path:
        """The memory-mapped file of a top-level key, in whichever layout the dataset has."""
        for base in (self.data / "tensors", self.data / "buffer" / "storage"):
            path = base / f"{key}.memmap"
            if path.is_file():
                return path
        raise RuntimeError(f"the dataset has no file for {key!r}")

    def metadata(self) -> dict:
        return json.loads((self.data / "metadata.json").read_text())

    def write_metadata(self, meta: dict) -> None:
        (self.data / "metadata.json").write_text(json.dumps(meta, indent=2))

    def edit_metadata(self, edit: Callable[[dict], None]) -> None:
        meta = self.metadata()
        edit(meta)
        self.write_metadata(meta)

    def payload(self, path: Path, *, torch_format: bool = False) -> Path:
        """Writes a pickle at ``path`` whose unpickling creates :attr:`marker`."""
        path.parent.mkdir(parents=True, exist_ok=True)
        if torch_format:
            import torch

            torch.save(_Payload(self.marker), path)
        else:
            import pickle

            path.write_bytes(pickle.dumps(_Payload(self.marker)))
        return path

    def set_value(self, key: str, row: int, value: float, *, resign: bool = False) -> None:
        """Writes ``value`` into the first float32 entry of ``row`` of a key's file.

        ``resign`` updates the file's checksum in the metadata, as if the dataset had
        been written with that value (the damage then has to be found by its content).
        """
        import numpy as np

        path = self.tensor_file(key)
        old = path.read_bytes()
        width = _row_width(self, key)
        arr = np.memmap(path, dtype=np.float32, mode="r+")
        arr[row * width] = value
        arr.flush()
        del arr
        if resign:
            self.resign(path, old)

    def resign(self, path: Path, old: bytes) -> None:
        """Updates the checksum the metadata's tensor table keeps for ``path`` (if it keeps one of ``old``)."""
        try:
            import xxhash
        except ImportError:
            return
        meta = self.metadata()
        for entry in meta.get("tensors") or []:
            if (isinstance(entry, dict) and entry.get("file") == path.name
                    and entry.get("xxh3_128") == xxhash.xxh3_128_hexdigest(old)):
                entry["xxh3_128"] = xxhash.xxh3_128_hexdigest(path.read_bytes())
        self.write_metadata(meta)


def _row_width(ws: Workspace, key: str) -> int:
    specs = ws.metadata()["specs"]
    shape = specs["observation_shape"] if key == "observation" else specs["action_shape"]
    width = 1
    for s in shape:
        width *= int(s)
    return width


def _snapshot(folder: Path) -> dict[str, tuple[int, str]]:
    files = {}
    if folder.is_dir():
        for path in sorted(folder.rglob("*")):
            if path.is_file() and "lock" not in path.name:
                files[str(path.relative_to(folder))] = (path.stat().st_size,
                                                        hashlib.sha256(path.read_bytes()).hexdigest())
    return files


def _changes(before: dict, after: dict) -> list[str]:
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    if not changed:
        return []
    return [f"changed on disk: {', '.join(changed[:3])}{' ...' if len(changed) > 3 else ''}"]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _wait_ready(ws: Workspace, proc: subprocess.Popen, log: Path, ready: str, timeout: float = 120) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if ready.startswith("stderr:"):
            if ready[len("stderr:"):] in log.read_text(errors="replace"):
                return True
        elif (ws.root / ready).exists():
            return True
        time.sleep(0.2)
    return False


def run_case(case: Case, fixtures: Fixtures, *, base: str | Path | None = None, timeout: float = 300) -> CaseResult:
    """Runs one case in a fresh folder below ``base`` and classifies it.

    Args:
        case: the case.
        fixtures: where the clean dataset and runs come from.
        base: the folder to make the case folder in (the system's temporary folder if ``None``).
        timeout: seconds before the run counts as hung.

    Returns:
        The :class:`CaseResult`; its message has the case folder written as ``TMP``.
    """
    t0 = time.perf_counter()
    unprivileged = case.needs_permissions and os.geteuid() == 0
    if unprivileged and shutil.which(UNPRIVILEGED[0]) is None:
        return CaseResult(case, "skipped", "file permissions do not bind root, and setpriv is missing")
    root = Path(tempfile.mkdtemp(prefix="case.", dir=base))
    if unprivileged:
        os.chown(root, NOBODY, NOBODY)
    ws = Workspace(root, fixtures)
    first = None
    try:
        if case.setup is not None:
            case.setup(ws)
        before = {folder: _snapshot(root / folder) for folder in case.unchanged}
        had_results = (ws.run / "results.json").exists()
        args = _merge(case.budget(), [f"hydra.run.dir={ws.run}"], [ws.fill(a) for a in case.args])
        if case.first is not None:
            log = root / "first.log"
            env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
            env.update(OMP_NUM_THREADS="1", WANDB_MODE="offline", WANDB_SILENT="true")
            with open(log, "w") as out:
                first = subprocess.Popen(
                    [sys.executable, str(fixtures.root / "scripts" / case.script),
                     *_merge(case.budget(), [ws.fill(a) for a in case.first], [f"hydra.run.dir={ws.run}"])],
                    cwd=root, env=env, stdout=out, stderr=subprocess.STDOUT, text=True)
            if not _wait_ready(ws, first, log, case.first_ready):
                return CaseResult(case, "unclear", "the first run never got going: "
                                  + (_lines(log.read_text(errors="replace")) or [""])[-1][:200])
        try:
            proc = fixtures.script(case.script, *args, cwd=root, timeout=timeout, unprivileged=unprivileged)
            returncode, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
        except subprocess.TimeoutExpired as err:
            returncode = None
            stdout = err.stdout.decode(errors="replace") if isinstance(err.stdout, bytes) else (err.stdout or "")
            stderr = err.stderr.decode(errors="replace") if isinstance(err.stderr, bytes) else (err.stderr or "")
        if first is not None:
            _stop(first)
        problems = []
        for folder in case.unchanged:
            problems += _changes(before[folder], _snapshot(root / folder))
        if returncode and not had_results and (ws.run / "results.json").is_file():
            problems.append("a refused run wrote results.json")
        if case.check is not None:
            problems += case.check(ws)
        outcome, message = classify(case, returncode, stdout, stderr, payload_ran=ws.marker.exists(),
                                    problems=problems, fragments=[ws.fill(f) for f in case.fragments])
        return CaseResult(case, outcome, _shown(message, root), returncode, time.perf_counter() - t0, problems)
    finally:
        if first is not None:
            _stop(first)
        _make_writable(root)
        shutil.rmtree(root, ignore_errors=True)


def _merge(*groups: Sequence[str]) -> list[str]:
    """Overrides in order, a later ``key=value`` replacing an earlier one of the same key."""
    merged: dict[str, str] = {}
    for group in groups:
        for arg in group:
            key = arg.split("=", 1)[0]
            merged.pop(key, None)
            merged[key] = arg
    return list(merged.values())


def _make_writable(root: Path) -> None:
    for path in [root, *root.rglob("*")]:
        if path.is_dir() and not path.is_symlink():
            path.chmod(0o755)


def _shown(message: str, root: Path) -> str:
    """The message as the docs show it: no paths of the machine it ran on, one trimmed line."""
    for folder, name in ((root.resolve(), "TMP"), (root, "TMP"), (WEIGHTS, "torchrl_il/experts/weights"),
                         (Path(sys.prefix), "VENV"), (ROOT, "."), (Path(tempfile.gettempdir()), "TMP")):
        message = message.replace(str(folder), name)
    message = " ".join(message.split())
    return message if len(message) <= 220 else message[:217] + "..."


def run_cases(cases: Sequence[Case], *, jobs: int = 2, base: str | Path | None = None,
              on_result: Callable[[CaseResult], None] | None = None) -> list[CaseResult]:
    """Runs ``cases`` on a pool of ``jobs`` threads (one subprocess each), in the order given.

    Args:
        cases: the cases.
        jobs: how many run at once.
        base: where the case folders and fixtures go (a new temporary folder if ``None``).
        on_result: called with each result as it comes.

    Returns:
        One :class:`CaseResult` per case, in the order of ``cases``.
    """
    own = base is None
    base = Path(tempfile.mkdtemp(prefix="bad_inputs.")) if own else Path(base)
    if own:
        base.chmod(0o711)  # the permission cases' user must reach its case folder
    fixtures = Fixtures(base / "fixtures")
    lock = threading.Lock()

    def one(case: Case) -> CaseResult:
        try:
            result = run_case(case, fixtures, base=base)
        except RuntimeError as err:  # a fixture that could not be made
            result = CaseResult(case, "unclear", f"harness: {err}"[:220])
        if on_result is not None:
            with lock:
                on_result(result)
        return result

    try:
        with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
            return list(pool.map(one, cases))
    finally:
        if own:
            shutil.rmtree(base, ignore_errors=True)


def summarize(results: Sequence[CaseResult]) -> dict[str, int]:
    """Counts of each outcome, and ``tried``."""
    counts = {"tried": len(results)}
    for outcome in OUTCOMES:
        counts[outcome] = sum(r.outcome == outcome for r in results)
    counts["as_expected"] = sum(r.ok for r in results)
    return counts


def _cell(text: str) -> str:
    return "`" + text.replace("`", "'").replace("|", "\\|") + "`" if text else ""


FIGURES = (
    ("tried", "cases tried"),
    ("refused", "refused in one line naming the cause"),
    ("hydra", "refused by Hydra's own message, naming the cause"),
    ("proceeded", "proceeded as they should"),
    ("unclear", "refused, but the line does not name the cause"),
    ("half_written", "left something half-written or changed on disk"),
    ("traceback", "ended in a Python traceback"),
    ("silent", "silently accepted"),
    ("payload", "payloads executed"),
    ("skipped", "not staged here (a permission case run as root without setpriv)"),
)


def render_markdown(results: Sequence[CaseResult], *, command: str) -> str:
    """The page ``docs/reliability.md``: the figures, then one table per group.

    Args:
        results: the results of :func:`run_cases`.
        command: the command that generated the page (written at its top).
    """
    counts = summarize(results)
    lines = [
        "# Every bad input: one line",
        "",
        f"Generated by `{command}`; not edited by hand.",
        "",
        "Each case runs the real entry point in a fresh temporary folder (`TMP` below) and is classified",
        "from its exit status, its output and the folder.",
        f"Training cases run on `{' '.join(TRAIN_ARGS)}`, collection cases on `{' '.join(COLLECT_ARGS)}`;",
        f"the interactive ones add `{' '.join(DAGGER_ARGS)}`.",
        "",
        "| outcome | cases |",
        "| --- | ---: |",
    ]
    lines += [f"| {label} | {counts[key]} |" for key, label in FIGURES]
    lines += ["", f"{counts['as_expected']} of {counts['tried']} cases ended as they should "
              "(refused naming the cause, or proceeded where running on is right).", ""]
    for group in GROUPS:
        rows = [r for r in results if r.case.group == group]
        if not rows:
            continue
        lines += [f"## {group}", "", "| case | command | outcome | message |", "| --- | --- | --- | --- |"]
        for r in rows:
            outcome = r.outcome if r.ok else f"**{r.outcome}**"
            lines.append(f"| {r.case.name} | {_cell(r.case.command())} | {outcome} | {_cell(r.message)} |")
        lines.append("")
    return "\n".join(lines)


def cheap_cases() -> list[Case]:
    """The cases refused before any training or collection: the parametrized test runs these."""
    return [c for c in CASES if c.cheap]


# ---------------------------------------------------------------- the setups


def _dataset(ws: Workspace) -> None:
    ws.dataset()


def _meta_edit(edit: Callable[[dict], None]) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        ws.dataset()
        ws.edit_metadata(edit)
    return setup


def _drop(key: str) -> Callable[[dict], None]:
    return lambda meta: meta.pop(key)


def _set(key: str, value) -> Callable[[dict], None]:
    return lambda meta: meta.__setitem__(key, value)


def _observation_size(meta: dict) -> None:
    meta["specs"]["observation_shape"] = [7]


def _empty(ws: Workspace) -> None:
    ws.dataset()
    for path in ws.data.rglob("*.memmap"):
        path.write_bytes(b"")
    ws.edit_metadata(lambda meta: meta.update(episodes=0, transitions=0, returns=[]))


def _storage_metadata(ws: Workspace) -> None:
    ws.dataset()
    candidates = [ws.data / "buffer" / "storage" / "meta.json",
                  *sorted((ws.data / "tensors").glob("*.json")), ws.data / "metadata.json"]
    target = next(p for p in candidates if p.is_file())
    target.write_text(target.read_text()[: len(target.read_text()) // 2])


def _corrupt_metadata(ws: Workspace) -> None:
    ws.dataset()
    (ws.data / "metadata.json").write_text('{"format_version": 1, "task": ')


def _truncate(key: str) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        ws.dataset()
        path = ws.tensor_file(key)
        with open(path, "r+b") as f:
            f.truncate(path.stat().st_size // 2)
    return setup


def _random_bytes(key: str, *, resign: bool = False) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        ws.dataset()
        path = ws.tensor_file(key)
        old = path.read_bytes()
        path.write_bytes(random.Random(0).randbytes(len(old)))
        if resign:
            ws.resign(path, old)
    return setup


def _non_finite(key: str, value: float, *, resign: bool = False) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        ws.dataset()
        ws.set_value(key, 3, value, resign=resign)
    return setup


def _prefetch(ws: Workspace) -> None:
    ws.dataset()
    buffer = ws.data / "buffer"
    ws.payload(buffer / "prefetch.pkl" if buffer.is_dir() else ws.data / "prefetch.pkl")


def _expert_files(weights: bytes | None, meta_edit: Callable[[dict], None] | None = None, *,
                  payload: bool = False, task: str = "cheetah_run") -> Callable[[Workspace], None]:
    """``TMP/expert.pt`` (given bytes, a payload, or the shipped weights) with its JSON beside it."""
    def setup(ws: Workspace) -> None:
        path = ws.root / "expert.pt"
        if payload:
            ws.payload(path, torch_format=True)
        elif weights is None:
            shutil.copy(WEIGHTS / f"{task}.pt", path)
        else:
            path.write_bytes(weights)
        meta = json.loads((WEIGHTS / f"{task}.json").read_text())
        if meta_edit is not None:
            meta_edit(meta)
        path.with_suffix(".json").write_text(json.dumps(meta))
    return setup


def _drop_fields(*names: str) -> Callable[[dict], None]:
    def edit(meta: dict) -> None:
        for name in names:
            meta.pop(name, None)
    return edit


def _bc_checkpoint(with_json: bool) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        path = ws.root / "bc" / "checkpoint.pt"
        path.parent.mkdir()
        shutil.copy(ws.fixtures.bc_run() / "checkpoint.pt", path)
        if with_json:
            meta = json.loads((WEIGHTS / "cheetah_run.json").read_text())
            meta.update(task="cartpole_balance", obs_dim=5, action_dim=1, action_low=[-1.0], action_high=[1.0])
            path.with_suffix(".json").write_text(json.dumps(meta))
    return setup


def _regular_file(ws: Workspace) -> None:
    (ws.root / "notadir").write_text("a regular file\n")


def _directory(name: str) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        (ws.run / name).mkdir(parents=True)
    return setup


def _read_only(folder: str) -> Callable[[Workspace], None]:
    def setup(ws: Workspace) -> None:
        path = ws.root / folder
        path.mkdir(parents=True)
        path.chmod(0o555)
    return setup


def _dagger_run(ws: Workspace) -> None:
    shutil.copytree(ws.fixtures.dagger_run(), ws.run)


def _killed_dagger_run(ws: Workspace) -> None:
    """A DAgger run killed after its rounds were committed, before ``results.json``."""
    _dagger_run(ws)
    (ws.run / "results.json").unlink()


def _finite_checkpoint(ws: Workspace) -> list[str]:
    path = ws.run / "checkpoint.pt"
    if not path.is_file():
        return []
    import torch

    try:
        state = torch.load(path, weights_only=True)
    except Exception as err:  # a checkpoint that cannot be read back is a problem of its own
        return [f"checkpoint.pt unreadable: {type(err).__name__}"]
    bad = [k for k, v in _tensors(state) if v.is_floating_point() and not torch.isfinite(v).all()]
    return [f"checkpoint.pt holds non-finite {bad[0]}"] if bad else []


def _tensors(obj, prefix: str = ""):
    import torch

    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _tensors(v, f"{prefix}.{k}" if prefix else str(k))


def _no_dataset(ws: Workspace) -> list[str]:
    return ["collect_demos.py wrote the dataset anyway"] if (ws.root / "ds").exists() else []


# ---------------------------------------------------------------- the cases

_DATA = "data.path={data}"
_LOCK = ("lock", "another run", "in use", "already running", "busy")
_NON_FINITE = ("nan", "non-finite", "not finite", "finite", "diverg")


def _exported(fmt: str, damage: Callable[[Path], None] | None = None) -> Callable[[Workspace], None]:
    """Exports the clean dataset as ``fmt`` (Minari or LeRobot v3) into ``data/``, then damages it."""
    def setup(ws: Workspace) -> None:
        from torchrl_il.data.interchange import export_dataset

        stage = export_dataset(ws.fixtures.dataset(), fmt, ws.root / "stage" / "cartpole_balance-expert-v0")
        stage.rename(ws.data)
        shutil.rmtree(ws.root / "stage")
        if damage is not None:
            damage(ws.data)
    return setup


def _h5_edit(edit: Callable) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        import h5py

        with h5py.File(folder / "data" / "main_data.hdf5", "r+") as f:
            edit(f["episode_0"])
    return damage


def _h5_nan(group) -> None:
    group["observations"][3, 0] = float("nan")


def _h5_strings(group) -> None:
    del group["actions"]
    group.create_dataset("actions", data=["left"] * (group["observations"].shape[0] - 1))


def _minari_task(folder: Path) -> None:
    meta_file = folder / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta["torchrl_il"]["task"] = "reacher_easy"
    meta_file.write_text(json.dumps(meta))


def _parquet_edit(edit: Callable) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        import pyarrow.parquet as pq

        file = folder / "data" / "chunk-000" / "file-000.parquet"
        pq.write_table(edit(pq.read_table(file)), file)
    return damage


def _parquet_nan_label(table):
    import pyarrow as pa

    values = table.column("action").combine_chunks()
    listed = pa.types.is_fixed_size_list(values.type)  # a 1-D action is a scalar column, as LeRobot writes it
    flat = (values.flatten() if listed else values).to_numpy(zero_copy_only=False).copy()
    flat[5] = float("nan")
    column = pa.FixedSizeListArray.from_arrays(pa.array(flat), values.type.list_size) if listed else pa.array(flat)
    return table.set_column(table.column_names.index("action"), "action", column)


def _parquet_strings(table):
    import pyarrow as pa

    index = table.column_names.index("observation.state")
    return table.set_column(index, "observation.state", pa.array(["x"] * table.num_rows))


def _truncate_file(*parts: str) -> Callable[[Path], None]:
    def damage(folder: Path) -> None:
        path = folder.joinpath(*parts)
        with open(path, "r+b") as f:
            f.truncate(path.stat().st_size // 2)
    return damage


def _config(name, *args, fragments, accept=("refused",), cheap=False, **kw) -> Case:
    return Case("Config", name, "train.py", tuple(args), tuple(fragments), accept=accept, cheap=cheap, **kw)


def _data(name, setup, *fragments, cheap=False, **kw) -> Case:
    return Case("Data", name, "train.py", (_DATA,), tuple(fragments), setup=setup, cheap=cheap,
                unchanged=("data",), **kw)


_HYDRA = ("hydra", "refused")

CASES: list[Case] = [
    # Config
    _config("a schema as the task", "env=base_env", fragments=("base_env",), accept=_HYDRA, cheap=True),
    _config("an unknown task", "env=nope", fragments=("nope",), accept=_HYDRA, cheap=True),
    _config("a learning rate that is not a number", "train.lr=fast", fragments=("train.lr",), accept=_HYDRA,
            cheap=True),
    _config("infinite learning rate", "train.lr=inf", fragments=("train.lr",), cheap=True),
    _config("NaN learning rate", "train.lr=nan", fragments=("train.lr",)),
    _config("negative learning rate", "train.lr=-0.001", fragments=("train.lr",)),
    _config("training diverges", "train.lr=1e6", "train.steps=200", fragments=_NON_FINITE, cheap=False,
            check=_finite_checkpoint),
    _config("batch above the training transitions", "train.batch_size=5000", fragments=("batch_size",),
            accept=("refused", "proceeded"), notice=("batch_size",), cheap=False),
    _config("a batch no memory holds", "train.batch_size=1000000000", fragments=("batch_size",), cheap=True),
    _config("zero batch", "train.batch_size=0", fragments=("batch_size",)),
    _config("no training steps", "train.steps=0", fragments=("train.steps",), accept=("proceeded", "refused"),
            notice=("untrained", "not trained"), cheap=False),
    _config("negative training steps", "train.steps=-5", fragments=("train.steps",)),
    _config("DAgger with a noise option", "algo=dagger", "algo.noise_std=nan", fragments=("noise_std",),
            accept=_HYDRA),
    _config("DART noise NaN", "algo=dart", "algo.noise_std=nan", fragments=("algo.noise_std",), cheap=True),
    _config("DART noise infinite", "algo=dart", "algo.noise_std=inf", fragments=("algo.noise_std",)),
    _config("DAgger beta0 NaN", "algo=dagger", "algo/beta_schedule=linear", "algo.beta_schedule.beta0=nan",
            fragments=("algo.beta_schedule.beta0",)),
    _config("noisy expert noise NaN", "expert=noisy", "expert.noise_std=nan", fragments=("expert.noise_std",)),
    _config("smoothed expert smoothing infinite", "expert=smoothed", "expert.smoothing=inf",
            fragments=("expert.smoothing",)),
    _config("gradient clip NaN", "train.grad_clip=nan", fragments=("train.grad_clip",)),
    _config("unknown learning-rate schedule", "train.lr_schedule=linear", fragments=("train.lr_schedule", "cosine")),
    _config("learning-rate floor NaN", "train.lr_schedule=cosine", "train.lr_final=nan", fragments=("train.lr_final",)),
    _config("label margin infinite", "loss.label_margin=inf", fragments=("loss.label_margin",)),
    _config("policy scale bound NaN", "policy.scale_lb=nan", fragments=("policy.scale_lb",)),
    _config("diffusion head with no DDIM step", "policy=diffusion", "policy.ddim_steps=0",
            fragments=("policy.ddim_steps",)),
    _config("ACT head whose attention heads do not divide its width", "policy=act", "policy.num_heads=3",
            fragments=("policy.num_heads", "policy.hidden_dim=64")),
    _config("action chunks for a head that cannot predict them", "policy=mog", "policy.chunk=4",
            fragments=("policy.chunk=4", "gaussian, deterministic, diffusion, act")),
    _config("action chunks executed past their end", "policy.chunk=4", "policy.execute=5",
            fragments=("policy.execute",)),
    _config("evaluation tolerance NaN", "eval.tolerance=nan", fragments=("eval.tolerance",)),
    _config("GAIL discount NaN", "algo=gail", "algo.gamma=nan", fragments=("algo.gamma",)),
    _config("no evaluation episodes", "eval.episodes=0", fragments=("eval.episodes",)),
    _config("no demonstrations", "data.num_demos=0", fragments=("data.num_demos",)),
    Case("Config", "collection of no episodes", "collect_demos.py", ("episodes=0", "out={root}/ds"),
         ("episodes",), cheap=True),
    Case("Config", "collection of an unknown task", "collect_demos.py", ("env=nope", "out={root}/ds"),
         ("nope",), accept=_HYDRA),
    # Data
    _data("no such dataset", None, "{data}"),
    _data("metadata without specs", _meta_edit(_drop("specs")), "specs", cheap=True),
    _data("metadata without transitions", _meta_edit(_drop("transitions")), "transitions", cheap=True),
    _data("observation size disagrees with the tensors", _meta_edit(_observation_size), "observation"),
    _data("fewer transitions than the tensors hold", _meta_edit(_set("transitions", 1500)), "transitions"),
    _data("episodes inflated", _meta_edit(_set("episodes", 20)), "episodes"),
    _data("transitions inflated", _meta_edit(_set("transitions", 1_000_000)), "transitions", cheap=True),
    _data("an empty dataset", _empty, "empty", "no transitions", "0 transitions", "no episodes", "0 episodes",
          cheap=True),
    _data("metadata.json not JSON", _corrupt_metadata, "metadata.json"),
    _data("storage metadata file corrupted", _storage_metadata, "meta.json", "metadata.json"),
    _data("truncated observation file", _truncate("observation"), "observation", cheap=True),
    _data("random bytes in the episode ids", _random_bytes("episode"), "episode"),
    _data("episode ids out of order, checksum updated", _random_bytes("episode", resign=True), "episode"),
    _data("NaN in observations", _non_finite("observation", float("nan")), "observation"),
    _data("NaN in observations, checksum updated", _non_finite("observation", float("nan"), resign=True),
          "observation"),
    _data("inf in observations, checksum updated", _non_finite("observation", float("inf"), resign=True),
          "observation"),
    _data("NaN in labels", _non_finite("expert_action", float("nan")), "expert_action", "label", cheap=True),
    _data("NaN in labels, checksum updated", _non_finite("expert_action", float("nan"), resign=True),
          "expert_action", "label", cheap=True),
    _data("inf in labels, checksum updated", _non_finite("expert_action", float("-inf"), resign=True),
          "expert_action", "label"),
    _data("Minari export of another task", _exported("minari", _minari_task), "reacher_easy", cheap=True),
    Case("Data", "Minari export trained on another task", "train.py", (_DATA, "env=point_mass_easy"),
         ("collected on task 'cartpole_balance'",), setup=_exported("minari"), unchanged=("data",)),
    _data("Minari export without actions", _exported("minari", _h5_edit(lambda g: g.__delitem__("actions"))),
          "actions"),
    _data("Minari export with string actions", _exported("minari", _h5_edit(_h5_strings)), "actions"),
    _data("truncated Minari file", _exported("minari", _truncate_file("data", "main_data.hdf5")),
          "main_data.hdf5", cheap=True),
    _data("NaN in Minari observations", _exported("minari", _h5_edit(_h5_nan)), "observation"),
    _data("LeRobot export without the action column",
          _exported("lerobot", _parquet_edit(lambda t: t.drop_columns(["action"]))), "action"),
    _data("LeRobot export with a string state column",
          _exported("lerobot", _parquet_edit(_parquet_strings)), "observation.state"),
    _data("truncated LeRobot data file", _exported("lerobot", _truncate_file("data", "chunk-000", "file-000.parquet")),
          "file-000.parquet"),
    _data("NaN in LeRobot labels", _exported("lerobot", _parquet_edit(_parquet_nan_label)), "expert_action",
          cheap=True),
    Case("Data", "a planted prefetch.pkl payload", "train.py", (_DATA,), ("prefetch.pkl",),
         accept=("proceeded", "refused"), setup=_prefetch, cheap=False),
    # Checkpoints and experts
    Case("Checkpoints and experts", "expert.path: random bytes", "train.py",
         ("env=cheetah_run", "expert=learned", "expert.path={root}/expert.pt"), ("expert.pt",),
         setup=_expert_files(random.Random(1).randbytes(4096)), cheap=True),
    Case("Checkpoints and experts", "expert.path: a pickle payload", "train.py",
         ("env=cheetah_run", "expert=learned", "expert.path={root}/expert.pt"), ("expert.pt",),
         setup=_expert_files(None, payload=True), cheap=True),
    Case("Checkpoints and experts", "expert.path: JSON missing fields", "train.py",
         ("env=cheetah_run", "expert=learned", "expert.path={root}/expert.pt"),
         ("expert.json", "obs_dim", "num_cells", "action_low"),
         setup=_expert_files(None, _drop_fields("obs_dim", "num_cells", "action_low"))),
    Case("Checkpoints and experts", "expert.path: another task's expert", "train.py",
         ("env=walker_walk", "expert=learned", "expert.path={weights}/cheetah_run.pt"), ("cheetah_run",),
         cheap=True),
    Case("Checkpoints and experts", "expert.path: a BC checkpoint", "train.py",
         ("expert=learned", "expert.path={root}/bc/checkpoint.pt"), ("checkpoint",), setup=_bc_checkpoint(False)),
    Case("Checkpoints and experts", "expert.path: a BC checkpoint with expert metadata", "train.py",
         ("expert=learned", "expert.path={root}/bc/checkpoint.pt"), ("checkpoint",), setup=_bc_checkpoint(True)),
    Case("Checkpoints and experts", "expert.path: no such file", "train.py",
         ("env=cheetah_run", "expert=learned", "expert.path={root}/missing.pt"), ("missing.pt",)),
    Case("Checkpoints and experts", "collection with a random-bytes expert", "collect_demos.py",
         ("env=cheetah_run", "expert=learned", "expert.path={root}/expert.pt", "out={root}/ds"), ("expert.pt",),
         setup=_expert_files(random.Random(2).randbytes(4096)), check=_no_dataset),
    # Filesystem and concurrency
    Case("Filesystem and concurrency", "results.json is a directory", "train.py", (), ("results.json",),
         setup=_directory("results.json")),
    Case("Filesystem and concurrency", "checkpoint.pt is a directory", "train.py", (), ("checkpoint.pt",),
         setup=_directory("checkpoint.pt")),
    Case("Filesystem and concurrency", "run folder below a regular file", "train.py",
         ("hydra.run.dir={root}/notadir/run",), ("notadir",), setup=_regular_file),
    Case("Filesystem and concurrency", "read-only run folder", "train.py", (), ("{run}", "writable", "permission"),
         setup=_read_only("run"), needs_permissions=True),
    Case("Filesystem and concurrency", "read-only parent of the run folder", "train.py",
         ("hydra.run.dir={root}/locked/run",), ("locked", "writable", "permission"),
         setup=_read_only("locked"), needs_permissions=True),
    Case("Filesystem and concurrency", "collect_demos.py out= below a regular file", "collect_demos.py",
         ("out={root}/notadir/ds",), ("notadir", "out="), setup=_regular_file),
    Case("Filesystem and concurrency", "collect_demos.py out= exists", "collect_demos.py",
         ("out={data}",), ("out=", "exists"), setup=_dataset, cheap=True, unchanged=("data",)),
    Case("Filesystem and concurrency", "collect_demos.py out= in a read-only folder", "collect_demos.py",
         ("out={root}/locked/ds",), ("locked", "writable", "permission"), setup=_read_only("locked"),
         needs_permissions=True),
    Case("Filesystem and concurrency", "a second BC run in the same folder", "train.py", (), _LOCK,
         first=("train.steps=200000", "train.progress=true"), first_ready="stderr:it/s"),
    Case("Filesystem and concurrency", "a second DAgger run in the same folder", "train.py", DAGGER_ARGS, _LOCK,
         first=(*DAGGER_ARGS, "algo.rounds=50", "algo.steps_per_round=5000"), first_ready="run/interactive"),
    # Resume
    Case("Resume", "a killed run resumed on another task", "train.py", (*DAGGER_ARGS, "env=cartpole_swingup"),
         ("task", "env"), setup=_killed_dagger_run, unchanged=("run/interactive",)),
    Case("Resume", "a killed run resumed with another seed", "train.py", (*DAGGER_ARGS, "seed=1"), ("seed",),
         setup=_killed_dagger_run, unchanged=("run/interactive",)),
    Case("Resume", "a killed run resumed with another budget", "train.py",
         (*DAGGER_ARGS, "algo.labels_per_round=200"), ("labels_per_round", "budget"), setup=_killed_dagger_run,
         unchanged=("run/interactive",)),
    Case("Resume", "a killed run resumed as another algorithm", "train.py", (*DAGGER_ARGS, "algo=dart"),
         ("algo",), setup=_killed_dagger_run, unchanged=("run/interactive",)),
    Case("Resume", "a finished run started on another task", "train.py", (*DAGGER_ARGS, "env=cartpole_swingup"),
         ("task", "env"), setup=_dagger_run, unchanged=("run/interactive",)),
    Case("Resume", "a finished run started with another seed", "train.py", (*DAGGER_ARGS, "seed=1"), ("seed",),
         setup=_dagger_run, unchanged=("run/interactive",)),
    Case("Resume", "fewer rounds than already done", "train.py", (*DAGGER_ARGS, "algo.rounds=1"),
         ("algo.rounds", "rounds"), accept=("refused", "proceeded"),
         notice=("algo.rounds", "already finished", "already done", "already has"), setup=_dagger_run),
]
