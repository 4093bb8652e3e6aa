"""The entry points turn ``OSError`` and ``RuntimeError`` into one line naming the path and the cause.

The traceback is shown only with ``HYDRA_FULL_ERROR=1``.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_il.cli import error_line

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("err, line", [
    (PermissionError(13, "Permission denied", "run/results.json"),
     "run/results.json: permission denied (PermissionError)"),
    (IsADirectoryError(21, "Is a directory", "run/results.json"), "run/results.json: is a directory (IsADirectoryError)"),
    (NotADirectoryError(20, "Not a directory", "file/run"), "file/run: not a directory (NotADirectoryError)"),
    (OSError(18, "Invalid cross-device link", "a", None, "b"), "a -> b: invalid cross-device link (OSError)"),
    (OSError(28, "No space left on device"), "no space left on device (OSError)"),
    (RuntimeError("PreviousAction needs a parent env\nmore"),
     "RuntimeError: PreviousAction needs a parent env (HYDRA_FULL_ERROR=1 shows the traceback)"),
    (FileNotFoundError("no dataset at x"), "no dataset at x"),
    (ValueError("train.lr must be positive, got -1"), "train.lr must be positive, got -1"),
])
def test_error_line_names_the_path_and_the_cause(err, line):
    assert error_line(err) == line


# scripts/train.py with the run raising what a full disk or a foreign file system raises.
_DRIVER = """
import sys, runpy
import torchrl_il.experiment as experiment
def run(cfg, output_dir, group=None, multirun=False):
    raise {error}
experiment.run = run
sys.argv = [{script!r}, "logger=none", "hydra.run.dir=" + {run_dir!r}]
runpy.run_path({script!r}, run_name="__main__")
"""


@pytest.mark.slow
@pytest.mark.parametrize("error, line", [
    ('IsADirectoryError(21, "Is a directory", "r/results.json")', "error: r/results.json: is a directory"),
    ('RuntimeError("the storage is full")', "error: RuntimeError: the storage is full"),
])
def test_train_prints_one_line_unless_asked_for_the_traceback(tmp_path, error, line):
    code = _DRIVER.format(error=error, script=str(ROOT / "scripts" / "train.py"), run_dir=str(tmp_path / "run"))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith(line), proc.stderr[-2000:]
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={**env, "HYDRA_FULL_ERROR": "1"},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "Traceback" in proc.stderr
