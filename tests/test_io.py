import json

import pytest
import torch

from torchrl_il.io import atomic_torch_save, atomic_write_json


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
