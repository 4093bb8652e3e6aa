"""The round store: one writer per run folder."""

import subprocess
import sys

import pytest

from torchrl_il.data.aggregation import RoundStore


def test_a_second_writer_is_refused_until_the_first_closes(tmp_path):
    with RoundStore(tmp_path / "run"):
        with pytest.raises(ValueError, match="another run is writing .*run; stop it or use another run directory"):
            RoundStore(tmp_path / "run")
    RoundStore(tmp_path / "run").close()  # released


@pytest.mark.slow
def test_a_killed_writer_releases_the_folder(tmp_path):
    code = ("import os, sys; from torchrl_il.data.aggregation import RoundStore; "
            f"s = RoundStore({str(tmp_path / 'run')!r}); print('locked', flush=True); sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    with pytest.raises(ValueError, match="another run is writing"):
        RoundStore(tmp_path / "run")
    proc.kill()
    proc.wait()
    RoundStore(tmp_path / "run").close()
