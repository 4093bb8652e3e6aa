import json
import os
import random
import stat
import warnings
from fractions import Fraction

import pytest
import torch

from torchrl_il.io import (
    CheckpointError,
    atomic_torch_save,
    atomic_write_json,
    load_torch_file,
    read_doc_section,
    write_benchmark_section,
)


def test_atomic_json_replaces_whole_file(tmp_path):
    path = tmp_path / "r.json"
    atomic_write_json({"a": 1}, path)
    atomic_write_json({"b": 2}, path)
    assert json.loads(path.read_text()) == {"b": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "r.json"
    with pytest.raises(TypeError):
        atomic_write_json({"a": object()}, path)
    assert list(tmp_path.iterdir()) == []

    class Boom:
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_torch_save({"x": Boom()}, tmp_path / "c.pt")
    assert list(tmp_path.iterdir()) == []


def test_torch_save_loads_weights_only(tmp_path):
    atomic_torch_save({"w": torch.ones(2), "step": 3}, tmp_path / "c.pt")
    state = torch.load(tmp_path / "c.pt", weights_only=True)
    assert state["step"] == 3 and torch.equal(state["w"], torch.ones(2))


def test_json_is_strict_and_takes_numpy_and_torch_scalars(tmp_path):
    import numpy as np

    path = atomic_write_json({"nan": float("nan"), "inf": [float("inf")], "np": np.float32(0.5),
                              "t": torch.tensor(3), "ok": 1.5}, tmp_path / "r.json")
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"nan": None, "inf": [None], "np": 0.5, "t": 3, "ok": 1.5}


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_files_get_the_users_umask(tmp_path, umask):
    previous = os.umask(umask)
    try:
        json_file = atomic_write_json({"a": 1}, tmp_path / "r.json")
        torch_file = atomic_torch_save({"w": torch.ones(1)}, tmp_path / "c.pt")
    finally:
        os.umask(previous)
    for path in (json_file, torch_file):
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask


def test_load_torch_file_refuses_anything_but_plain_tensors_in_one_line(tmp_path):
    atomic_torch_save({"w": torch.ones(2), "step": 3}, tmp_path / "ok.pt")
    assert load_torch_file(tmp_path / "ok.pt")["step"] == 3
    with pytest.raises(CheckpointError, match=r"^checkpoint .*missing.pt does not exist or is not a file$"):
        load_torch_file(tmp_path / "missing.pt")
    torch.save({"f": Fraction(1, 2)}, tmp_path / "object.pt")
    with pytest.raises(CheckpointError, match="holds objects other than tensors and numbers"):
        load_torch_file(tmp_path / "object.pt")
    rng = random.Random(0)
    for i in range(200):  # whatever random bytes a torch parser meets, one line
        path = tmp_path / f"random{i}.pt"
        path.write_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400))))
        with pytest.raises(CheckpointError) as err:
            load_torch_file(path, what="expert")
        assert "\n" not in str(err.value) and str(err.value).startswith(f"expert {path} cannot be read safely")
    # Bytes that open like a pickle of another protocol: refused without torch's warning about it.
    path = tmp_path / "protocol.pt"
    path.write_bytes(b"\x80\xa8" + bytes(rng.randrange(256) for _ in range(400)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(CheckpointError, match="cannot be read safely"):
            load_torch_file(path)
    assert not caught, [str(w.message) for w in caught]


def test_a_benchmark_section_holds_its_command_lines_and_load_and_is_rewritten_in_place(tmp_path):
    page = tmp_path / "benchmarks.md"
    page.write_text("# Benchmarks\n\n<!-- speed -->\nold\n<!-- /speed -->\n\ntail\n")
    write_benchmark_section(page, "speed", "Speed", "python bench.py --doc x", ["a  1.00", "b  2.00"])
    section = read_doc_section(page, "speed")
    assert section.splitlines()[1:7] == ["## Speed", "", "```", "$ python bench.py --doc x", "a  1.00", "b  2.00"]
    assert f"nproc: {os.cpu_count()}, load average after: " in section and "old" not in section
    assert page.read_text().startswith("# Benchmarks\n") and page.read_text().endswith("\ntail\n")
