"""Presets hold only what their study varies; everything else comes from the defaults.

A preset (``conf/experiment/*.yaml``) may set budgets (:data:`BUDGETS`), how its jobs
run (:data:`PLUMBING`, and anything under ``hydra``: the launcher, the sweep folder),
the values it sweeps (``hydra.sweeper.params``) and the variables its table compares
(:data:`STUDIES`). The commands of ``train.py`` that the Makefile and ``docs/results.md``
quote to make a table obey the same rule. A learner setting, a task default or an
algorithm's option in a preset would make its table an artefact of that preset.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from tests.config.test_quoted_commands import quoted_commands

ROOT = Path(__file__).resolve().parents[2]
PRESETS = ROOT / "conf" / "experiment"

#: How much a study spends: demonstrations, rounds and their labels, environment steps,
#: gradient steps of one-shot training, evaluation episodes, and checkpoints and
#: evaluations along a long run.
BUDGETS = {
    "data.num_demos", "algo.rounds", "algo.labels_per_round", "algo.env_steps", "algo.eval_every",
    "algo.checkpoint_every", "train.steps", "eval.episodes", "eval.sample",
}
#: How the jobs run, which changes no result (progress bars, threads, the logger), and the seeds.
PLUMBING = {"train.progress", "train.threads", "logger", "logger.kind", "logger.mode", "seed", "eval.seed"}
#: preset -> the variables its table compares that it sets rather than sweeps, each with why.
STUDIES: dict[str, dict[str, str]] = {
    "adversarial": {"algo": "the adversarial table's GAIL rows"},
    "adversarial_bc": {"algo": "the adversarial table's BC rows"},
    "adversarial_dagger": {"algo": "the adversarial table's DAgger rows"},
    "adversarial_bcinit": {"algo.bc_steps": "GAIL with its actor initialised by BC, the row it adds"},
    "chunking": {"backbone": "the Markov backbone: the chunk, not a history, is what varies"},
    "copycat": {"backbone.length": "the shortest history that can copy the previous action",
                "loss.action_dropout": "the mitigation its quoted commands compare"},
    "copycat_mitigation": {"algo": "DAgger as the mitigation of copycat",
                           "algo.mix_mode": "whole episodes of one policy, so that a history is one policy's",
                           "backbone.previous_action": "the copycat input the mitigation is tested on",
                           "backbone": "the backbones its quoted commands compare",
                           "backbone.observation": "the observations its quoted commands compare"},
    "memory": {"env": "the task that needs memory",
               "backbone.length": "the window that covers the cue",
               "backbone.sequence_length": "training slices of a whole episode, so that the cue is in them",
               "backbone.slice_from": "slices from the episode start, where the cue is",
               "train.batch_size": "whole-episode slices: a batch of 8 episodes"},
    "multimodal": {"env": "the task with two ways around the obstacle"},
    "multimodal_unimodal": {"algo": "each head inside DAgger", "env": "the tasks its quoted commands check"},
    "multimodal_unimodal_diffusion_act": {
        "policy.chunk": "ACT one action at a time under corrective BC, whose perturbed states no trajectory "
                        "continues",
        "algo.steps_per_round": "the diffusion head's gradient steps, which the check may raise (and reports)"},
    "nonmarkov": {"env": "the tasks of the history table", "backbone": "the history backbone"},
    "nonmarkov_recurrent": {"backbone": "the recurrent backbones"},
}


def _keys(node: dict, prefix: str = "") -> set[str]:
    """The dotted keys a YAML mapping sets, leaves only."""
    out = set()
    for key, value in node.items():
        name = f"{prefix}{key}"
        out |= _keys(value, f"{name}.") if isinstance(value, dict) else {name}
    return out


def _set_keys(path: Path) -> set[str]:
    """What a preset sets: its keys outside ``hydra`` and the groups its defaults list overrides."""
    node = yaml.safe_load(path.read_text()) or {}
    keys = _keys({k: v for k, v in node.items() if k not in ("defaults", "hydra")})
    for entry in node.get("defaults", []):
        if isinstance(entry, dict):
            for group in entry:
                name = group.removeprefix("override ").strip("/")
                if name != "hydra/launcher":
                    keys.add(name)
    return keys


def _allowed(preset: str) -> set[str]:
    node = yaml.safe_load((PRESETS / f"{preset}.yaml").read_text()) or {}
    swept = set((node.get("hydra", {}).get("sweeper", {}) or {}).get("params", {}) or {})
    parents = [e for e in node.get("defaults", []) if isinstance(e, str) and e != "_self_"]
    inherited = set().union(*(_allowed(p) for p in parents)) if parents else set()
    return BUDGETS | PLUMBING | swept | set(STUDIES.get(preset, {})) | inherited


def _extra_keys(preset: str, keys: set[str]) -> list[str]:
    return sorted(k for k in keys if not k.startswith("hydra.") and k.lstrip("+~") not in _allowed(preset))


@pytest.mark.parametrize("path", sorted(PRESETS.glob("*.yaml")), ids=lambda p: p.stem)
def test_a_preset_sets_only_budgets_plumbing_and_its_study(path):
    extra = _extra_keys(path.stem, _set_keys(path))
    assert not extra, f"{path.relative_to(ROOT)} sets {', '.join(extra)}: not a budget nor what its table compares"


def _table_commands():
    for c in quoted_commands():
        if c.script == "train.py" and not c.skipped and c.where.split(":")[0] in ("Makefile", "docs/results.md"):
            presets = [a.split("=", 1)[1] for a in c.args if a.startswith("+experiment=")]
            if presets:
                yield pytest.param(c, presets[0], id=c.where)


@pytest.mark.parametrize("command, preset", list(_table_commands()))
def test_a_quoted_table_command_sets_only_budgets_plumbing_and_its_study(command, preset):
    keys = {a.split("=", 1)[0] for a in command.args if "=" in a and not a.startswith("+experiment=")}
    extra = _extra_keys(preset, keys)
    assert not extra, f"{command.where}: {' '.join(command.args)} sets {', '.join(extra)}"


def test_the_rule_refuses_a_learner_setting():
    assert _extra_keys("interactive", {"policy.scale_lb", "train.lr", "seed", "hydra.sweep.dir"}) == [
        "policy.scale_lb", "train.lr"]
    assert "policy.activation" not in _allowed("bc_demos")
    assert len(list(_table_commands())) >= 15
