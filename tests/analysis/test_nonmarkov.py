"""The non-Markovian study's tables: grouping, significant drops, recovery, and the script."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from torchrl_il.analysis.nonmarkov import (
    backbone_label,
    chunks_section,
    copycat_rows,
    copycat_section,
    history_section,
    load_runs,
    memory_section,
    significant_drop,
)
from torchrl_il.run_dir import NoRunsSelectedError

ROOT = Path(__file__).resolve().parents[2]


def write_run(root: Path, name: str, *, task="cartpole_balance", algo="bc", backbone=None, value=1.0,
              success=None, expert="scripted", seed=0, val_loss=-1.0, val_error=None, loss=None,
              chunk=1) -> None:
    run = root / name
    (run / ".hydra").mkdir(parents=True)
    backbone = backbone or {"name": "mlp"}
    result = {"task": task, "algo": algo, "policy": "gaussian", "backbone": backbone, "seed": seed,
              "eval": {"normalized_return": value, "success_rate": success, "val_loss": val_loss, "episodes": 10,
                       "val_action_error": val_error},
              "data": {"demo_episodes": 10, "expert_labels": 10000}}
    (run / "results.json").write_text(json.dumps(result))
    cfg = {"expert": {"kind": expert}, "algo": {"name": algo, "mix_mode": "episode"}, "backbone": backbone,
           "train": {"steps": 100, "batch_size": 64}, "loss": loss or {}, "policy": {"chunk": chunk}}
    (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))


def test_significant_drop_needs_separate_intervals():
    assert significant_drop([1.0, 0.98, 0.99], [0.5, 0.52, 0.49])
    assert not significant_drop([1.0, 0.5, 0.9], [0.8, 0.6, 0.95])
    assert not significant_drop([0.5, 0.52, 0.49], [1.0, 0.98, 0.99])  # a rise is no drop


def test_backbone_label():
    assert backbone_label({"name": "history", "length": 8}) == "history k=8"
    assert backbone_label({"name": "lstm", "length": 8}) == "lstm"


def test_copycat_rows_find_the_drop_and_the_recovery(tmp_path):
    for seed, (clean, copy, drop, dagger) in enumerate([(1.0, 0.3, 0.95, 0.6), (0.98, 0.35, 0.97, 0.7),
                                                         (0.99, 0.25, 0.9, 0.65)]):
        write_run(tmp_path, f"clean{seed}", value=clean, seed=seed)
        write_run(tmp_path, f"copy{seed}", value=copy, seed=seed, backbone={"name": "mlp", "previous_action": True})
        write_run(tmp_path, f"drop{seed}", value=drop, seed=seed,
                  backbone={"name": "mlp", "previous_action": True}, loss={"action_dropout": 0.5})
        write_run(tmp_path, f"dagger{seed}", value=dagger, seed=seed, algo="dagger",
                  backbone={"name": "mlp", "previous_action": True})
    (row,) = copycat_rows(load_runs(tmp_path))
    assert row["drop"]
    assert row["recovery"]["action dropout 0.5"] == pytest.approx((0.95 + 0.97 + 0.9) / (1.0 + 0.98 + 0.99))
    assert row["recovery"]["dagger (mix per episode, 10k labels)"] < 0.9


def _copycat_runs(root):
    for seed, (clean, copy, drop, dagger) in enumerate([(1.0, 0.3, 0.95, 0.6), (0.98, 0.35, 0.97, 0.7),
                                                         (0.99, 0.25, 0.9, 0.65)]):
        write_run(root, f"clean{seed}", value=clean, seed=seed)
        write_run(root, f"copy{seed}", value=copy, seed=seed, backbone={"name": "mlp", "previous_action": True})
        write_run(root, f"drop{seed}", value=drop, seed=seed,
                  backbone={"name": "mlp", "previous_action": True}, loss={"action_dropout": 0.5})
        write_run(root, f"dagger{seed}", value=dagger, seed=seed, algo="dagger",
                  backbone={"name": "mlp", "previous_action": True})
    return root


def test_memory_section_tabulates_success_by_backbone(tmp_path):
    for seed, mlp in enumerate((0.4, 0.5, 0.6)):
        write_run(tmp_path / "runs", f"mlp{seed}", task="point_mass_cue", value=mlp, success=mlp, seed=seed)
        write_run(tmp_path / "runs", f"lstm{seed}", task="point_mass_cue", value=1.0, success=1.0, seed=seed,
                  backbone={"name": "lstm"})
    text = memory_section(tmp_path / "runs", png=tmp_path / "m.png")
    assert "| mlp | 3 | 50% ± 25 | 40%, 50%, 60% | 0.500 ± 0.248 | -1.00 ± 0.00 |" in text
    assert "| lstm | 3 | 100% ± 0 | 100%, 100%, 100% | 1.000 ± 0.000 | -1.00 ± 0.00 |" in text
    assert "- mlp (Markov): success 50%, at most 60%: yes." in text
    assert "- lstm: success 100%, at least 90%: yes." in text
    assert "--doc docs/results.md --png " in text and text.endswith("(m.png)\n")
    assert (tmp_path / "m.png").stat().st_size > 1000
    with pytest.raises(NoRunsSelectedError, match="no point_mass_cue runs below"):
        memory_section(_copycat_runs(tmp_path / "other"))


def test_history_section_finds_the_history_length_that_suffices(tmp_path):
    for seed in range(2):
        for k, error in ((1, 0.30), (2, 0.10), (4, 0.101), (8, 0.2)):
            write_run(tmp_path, f"h{k}_{seed}", expert="delayed", seed=seed, value=1 - error,
                      val_error=error + seed / 1000, backbone={"name": "history", "length": k})
        write_run(tmp_path, f"gru{seed}", expert="delayed", seed=seed, value=0.5, val_error=0.05,
                  backbone={"name": "gru"})
    text = history_section(tmp_path, doc="page.md", png=None)
    assert "| cartpole_balance | delayed | history k=1 | 2 |" in text
    assert "| cartpole_balance | delayed | gru | 2 |" in text
    line = next(l for l in text.splitlines() if l.startswith("- cartpole_balance, delayed expert"))
    assert line.startswith("- cartpole_balance, delayed expert: the validation action error is lowest at k=2 "
                           "(0.1005, k=1: 0.3005); it stops improving from k=2 on")
    assert line.endswith("Best return at k=2 (0.900), k=1 (Markov) 0.700; gru: action error 0.0500, return 0.500.")


def test_chunks_section_tabulates_the_chunk_lengths_beside_the_history_windows(tmp_path):
    for seed in range(2):
        for k, value in ((1, 0.50), (4, 0.80), (16, 0.60)):
            write_run(tmp_path / "chunks", f"c{k}_{seed}", expert="smoothed", seed=seed, chunk=k,
                      value=value + seed / 100, val_error=k / 100)
        for k, error in ((1, 0.3), (4, 0.1)):
            write_run(tmp_path / "hist", f"h{k}_{seed}", expert="smoothed", seed=seed, value=0.4 + k / 10,
                      val_error=error, backbone={"name": "history", "length": k})
        write_run(tmp_path / "hist", f"d{seed}", expert="delayed", seed=seed, value=0.1, val_error=0.01,
                  backbone={"name": "history", "length": 2})
    text = chunks_section(tmp_path / "chunks", doc="page.md", history=tmp_path / "hist")
    rows = [line for line in text.splitlines() if line.startswith("| cartpole_balance")]
    assert [r.split(" | ")[2] for r in rows] == ["chunk k=1", "chunk k=4", "chunk k=16", "history k=1",
                                                "history k=4 (lowest error)"]
    assert rows[1] == "| cartpole_balance | smoothed | chunk k=4 | 2 | 0.0400 ± 0.0000 | 0.805 ± 0.064 |"
    assert f"--history {tmp_path / 'hist'} --doc page.md" in text
    line = next(l for l in text.splitlines() if l.startswith("- cartpole_balance, smoothed expert"))
    assert line == ("- cartpole_balance, smoothed expert: best return at k=4 (0.805 ± 0.064), k=1 0.505 ± 0.064 "
                    "(intervals apart); history k=1: 0.500 ± 0.000; history k=4 (lowest error): 0.800 ± 0.000.")
    alone = chunks_section(tmp_path / "chunks")
    assert "history k=1" not in alone and "| chunk k=16 |" in alone


def test_copycat_section_reports_the_drop_and_the_best_mitigation(tmp_path):
    text = copycat_section(_copycat_runs(tmp_path))
    assert "| task | observation | backbone | without | with | significant drop | action dropout 0.5 | " in text
    assert ("- cartpole_balance, full, mlp: significant drop; best mitigation action dropout 0.5 recovers 95% of "
            "the return without the nuisance (at least 90%: yes).") in text


def run_script(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "nonmarkov.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_script_writes_its_sections(tmp_path):
    runs = tmp_path / "runs"
    for seed in range(3):
        write_run(runs, f"mlp{seed}", task="point_mass_cue", value=0.3, success=0.5, seed=seed)
        write_run(runs, f"lstm{seed}", task="point_mass_cue", value=1.0, success=1.0, seed=seed,
                  backbone={"name": "lstm"})
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n")
    proc = run_script("memory", runs, "--doc", doc, "--png", tmp_path / "m.png")
    assert proc.returncode == 0, proc.stderr
    text = doc.read_text()
    assert "<!-- nonmarkov-memory -->" in text and "lstm: success 100%, at least 90%: yes." in text
    assert "mlp (Markov): success 50%, at most 60%: yes." in text
    assert (tmp_path / "m.png").stat().st_size > 0
    bad = run_script("memory", tmp_path / "nowhere")
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1].startswith("error: ") and "not a directory" in bad.stderr
