"""Every command line that the Makefile, the README, the docs and the presets quote for a Hydra script composes.

Each quoted command is parsed as the shell would (environment assignments in front,
quoting, ``\\`` continuations, ``$(PY)``), its overrides are composed with Hydra's
``compose`` without running anything, and a ``train.py`` config is checked by
:func:`torchrl_il.config.validate`. A multirun composes the first value of every sweep, its
own and its preset's (``hydra.sweeper.params``); the slow test composes every value of
every sweep, each beside the first value of the others.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError

from torchrl_il.config import register_collect_config, register_configs, register_train_expert_config, validate

ROOT = Path(__file__).resolve().parents[2]
CONF = ROOT / "conf"
# The scripts that are Hydra apps, each with its primary config.
HYDRA_APPS = {"train.py": "config", "collect_demos.py": "collect", "train_expert.py": "train_expert"}
# Files that quote commands which are not meant to run as they stand.
NOT_SOURCES = {"docs/reliability.md": "the table of bad inputs: every command there is meant to be refused"}
# An interpreter running a script of the repository: python, .venv/bin/python, python3, or make's $(PY).
_START = re.compile(r"(?:^|(?<=[\s`(\"']))(?:\S*/)?(?:python3?|\$\(PY\))\s+scripts/(?P<script>[\w.-]+\.py)")


@dataclass(frozen=True)
class Quoted:
    """One command found in a file: where it is, the script and its arguments, or why it is skipped."""

    where: str
    script: str
    args: tuple[str, ...] = ()
    multirun: bool = False
    skipped: str = ""


def logical_lines(text: str, *, comments_only: bool = False) -> list[tuple[int, str]]:
    """The lines of ``text`` with ``\\`` continuations joined, each with its first line number.

    Args:
        text: a file's text.
        comments_only: keep only ``#`` comment lines, without their ``#`` (YAML files).

    Returns:
        ``(line_number, line)`` pairs, 1-based.
    """
    out: list[tuple[int, str]] = []
    pending: tuple[int, str] | None = None
    for number, line in enumerate(text.splitlines(), start=1):
        if comments_only:
            stripped = line.lstrip()
            if not stripped.startswith("#"):
                pending = None
                continue
            line = stripped[1:]
        if pending is not None:
            number, line = pending[0], pending[1] + " " + line.strip()
        if line.rstrip().endswith("\\"):
            pending = (number, line.rstrip()[:-1].rstrip())
            continue
        pending = None
        out.append((number, line))
    if pending is not None:
        out.append(pending)
    return out


def _inside_quotes(before: str) -> str | None:
    """The quote character left open in ``before`` (the command is an argument of another), if any."""
    open_quote = None
    for char in before:
        if open_quote is None and char in "\"'`":
            open_quote = char
        elif char == open_quote:
            open_quote = None
    return open_quote


def parse_line(line: str, where: str) -> list[Quoted]:
    """Every script command in one logical line.

    Args:
        line: a line with its continuations joined.
        where: ``file:line`` of the command, kept with it.

    Returns:
        One :class:`Quoted` per command, with ``skipped`` set (and no arguments) when its
        arguments cannot be read without running a shell.
    """
    starts = list(_START.finditer(line))
    found = []
    for i, match in enumerate(starts):
        rest = line[match.end(): starts[i + 1].start() if i + 1 < len(starts) else len(line)]
        quote = _inside_quotes(line[: match.start()])
        if quote is not None:  # quoted as an argument of another command: the quote ends it
            rest = rest.split(quote, 1)[0]
        rest = rest.split("`", 1)[0]  # an inline code span ends the command
        script = match["script"]
        if re.search(r"\$\{?\w|\$\(", rest):
            found.append(Quoted(where, script, skipped="a make or shell variable in the arguments"))
            continue
        if re.search(r"<[^>]*>", rest):
            found.append(Quoted(where, script, skipped="a <placeholder> for the reader to fill in"))
            continue
        lexer = shlex.shlex(rest, posix=True, punctuation_chars=";&|")
        lexer.whitespace_split = True
        lexer.commenters = "#"
        try:
            tokens = list(lexer)
        except ValueError as err:
            found.append(Quoted(where, script, skipped=f"cannot be split as the shell would: {err}"))
            continue
        args, multirun = [], False
        for token in tokens:
            if token and set(token) <= set(";&|"):  # the next command of a list or pipeline
                break
            if token in ("-m", "--multirun"):
                multirun = True
            else:
                args.append(token)
        found.append(Quoted(where, script, tuple(args), multirun))
    return found


def _sources() -> list[Path]:
    files = [ROOT / "Makefile", ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted(CONF.rglob("*.yaml"))]
    return [f for f in files if f.relative_to(ROOT).as_posix() not in NOT_SOURCES]


def quoted_commands() -> list[Quoted]:
    """Every script command quoted in the Makefile, README.md, docs/*.md and the YAML comments of conf/."""
    found = []
    for path in _sources():
        name = path.relative_to(ROOT).as_posix()
        text = path.read_text()
        if path.name == "Makefile":
            text = text.replace("$$", "$")
        for number, line in logical_lines(text, comments_only=path.suffix == ".yaml"):
            found.extend(parse_line(line, f"{name}:{number}"))
    return found


def compositions(overrides: list[str], *, multirun: bool, every_value: bool = True) -> list[list[str]]:
    """The override lists to compose for one command: the first value of each sweep, then each other value.

    Args:
        overrides: the command's overrides, sweeps (``a,b``, ``range(3)``) among them.
        multirun: whether the command runs with ``-m``.
        every_value: also each other value of each sweep; otherwise only the first values.

    Raises:
        ValueError: a sweep (``a,b``) in a command that is not a multirun, which Hydra refuses too.
    """
    parsed = OverridesParser.create().parse_overrides(overrides)
    values = []
    for override, text in zip(parsed, overrides):
        if override.is_sweep_override():
            if not multirun:
                raise ValueError(f"{text} is a sweep in a command without -m")
            key = override.get_key_element()
            values.append([f"{key}={v}" for v in override.sweep_string_iterator()])
        else:
            values.append([text])
    first = [v[0] for v in values]
    out = [first]
    for i, choices in enumerate(values if every_value else []):
        out.extend(first[:i] + [choice] + first[i + 1:] for choice in choices[1:])
    return out


def _compose(config_name: str, overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base=None, config_dir=str(CONF)):
        return compose(config_name=config_name, overrides=overrides, return_hydra_config=True)


def check_command(script: str, args: list[str], *, multirun: bool, every_value: bool = False) -> int:
    """Composes (and for ``train.py`` validates) the compositions of one command; returns how many.

    Args:
        script: the script's file name, one of :data:`HYDRA_APPS`.
        args: its overrides.
        multirun: whether the command runs with ``-m``.
        every_value: compose every value of every sweep, not only the first values.

    Raises:
        ConfigCompositionException, ConfigKeyError, ConfigError, ValueError: the command does
            not compose or does not validate.
    """
    config_name = HYDRA_APPS[script]
    count = 0
    for overrides in compositions(args, multirun=multirun, every_value=every_value):
        cfg = _compose(config_name, overrides)
        runs = [overrides]
        params = OmegaConf.select(cfg, "hydra.sweeper.params") if multirun else None
        if params:
            # The preset's sweep; a key the command line sets itself is the command line's.
            own = {o.split("=", 1)[0].lstrip("+~") for o in overrides}
            sweep = [f"{k}={v}" for k, v in params.items() if k.lstrip("+~") not in own]
            extras = compositions(sweep, multirun=True, every_value=every_value) if sweep else [[]]
            runs = [overrides + extra for extra in extras]
        for run in runs:
            cfg = cfg if run is overrides else _compose(config_name, run)
            if script == "train.py":
                validate(cfg)
            count += 1
    return count


COMMANDS = quoted_commands()
HYDRA_COMMANDS = [c for c in COMMANDS if c.script in HYDRA_APPS and not c.skipped]
# One composition per distinct command, named after every place that quotes it.
DISTINCT: dict[tuple, list[str]] = {}
for _c in HYDRA_COMMANDS:
    DISTINCT.setdefault((_c.script, _c.args, _c.multirun), []).append(_c.where)


@pytest.fixture(scope="module", autouse=True)
def _schemas():
    register_configs()
    register_collect_config()
    register_train_expert_config()
    yield
    GlobalHydra.instance().clear()


def test_the_commands_are_found_in_every_kind_of_source():
    places = {c.where.split(":")[0] for c in HYDRA_COMMANDS}
    assert {"Makefile", "README.md", "docs/results.md", "docs/learned_experts.md", "conf/collect.yaml",
            "conf/experiment/multimodal_unimodal.yaml"} <= places
    assert {c.script for c in HYDRA_COMMANDS} == set(HYDRA_APPS)
    assert len(HYDRA_COMMANDS) >= 60


def test_only_the_known_commands_are_skipped():
    skipped = sorted((c.where, c.skipped) for c in COMMANDS if c.skipped and c.script in HYDRA_APPS)
    assert skipped == [
        ("conf/train_expert.yaml:2", "a <placeholder> for the reader to fill in"),
        ("docs/learned_experts.md:55", "a <placeholder> for the reader to fill in"),
    ]


def test_every_quoted_script_exists():
    missing = [f"{c.where}: scripts/{c.script}" for c in COMMANDS if not (ROOT / "scripts" / c.script).is_file()]
    assert not missing


@pytest.mark.parametrize("command", list(DISTINCT), ids=[",".join(w) for w in DISTINCT.values()])
def test_quoted_command_composes(command):
    script, args, multirun = command
    assert check_command(script, list(args), multirun=multirun) == 1


SWEEPS = {command: where for command, where in DISTINCT.items() if command[2]}


@pytest.mark.slow
@pytest.mark.parametrize("command", list(SWEEPS), ids=[",".join(w) for w in SWEEPS.values()])
def test_every_value_of_a_quoted_sweep_composes(command):
    script, args, multirun = command
    assert check_command(script, list(args), multirun=multirun, every_value=True) >= 1


# The parser and the check, on lines made up for them.


def test_a_line_with_prefixes_quotes_continuations_and_a_second_command():
    text = ("\tOMP_NUM_THREADS=1 $(PY) scripts/train.py -m env=a,b 'train.lr=1e-3' \\\n"
            "\t  seed=0 & \\\n\t$(PY) scripts/collect_demos.py out=x   # a comment\n")
    ((number, line),) = logical_lines(text)
    assert number == 1
    first, second = parse_line(line, "Makefile:1")
    assert first == Quoted("Makefile:1", "train.py", ("env=a,b", "train.lr=1e-3", "seed=0"), multirun=True)
    assert second == Quoted("Makefile:1", "collect_demos.py", ("out=x",))


def test_inline_code_and_a_command_quoted_as_an_argument():
    (inline,) = parse_line("see (`python scripts/train.py --multirun +experiment=x`), not y", "a.md:3")
    assert inline.args == ("+experiment=x",) and inline.multirun
    (agg, inner) = parse_line('$(PY) scripts/aggregate.py m --command "python scripts/train.py algo=dagger" --x 1',
                              "Makefile:2")
    assert agg.script == "aggregate.py" and inner == Quoted("Makefile:2", "train.py", ("algo=dagger",))
    assert parse_line("`scripts/train.py env=nope` is refused", "b.md:1") == []


def test_yaml_comments_are_read_and_values_are_not():
    text = "# run:\n#   python scripts/train.py -m a=1 \\\n#     b=2\nkey: python scripts/train.py c=3\n"
    lines = logical_lines(text, comments_only=True)
    assert lines == [(1, " run:"), (2, "   python scripts/train.py -m a=1 b=2")]


def test_variables_and_placeholders_are_skipped_with_a_reason():
    (var,) = parse_line("$(PY) scripts/train.py env=$$t hydra.run.dir=$(OUT)", "Makefile:9")
    (holder,) = parse_line("python scripts/train_expert.py run_dir=<its dir> resume=true", "c.yaml:2")
    assert var.skipped == "a make or shell variable in the arguments" and not var.args
    assert holder.skipped == "a <placeholder> for the reader to fill in"


def test_sweeps_expand_each_value_beside_the_first_of_the_others():
    assert compositions(["env=a,b", "seed=0,1,2", "x=1"], multirun=True) == [
        ["env=a", "seed=0", "x=1"], ["env=b", "seed=0", "x=1"], ["env=a", "seed=1", "x=1"], ["env=a", "seed=2", "x=1"]]
    with pytest.raises(ValueError, match="without -m"):
        compositions(["seed=0,1"], multirun=False)


def test_a_command_with_an_unknown_option_fails():
    (good,) = parse_line("python scripts/train.py -m env=reacher_easy,point_mass_easy seed=0,1", "fake:1")
    assert check_command(good.script, list(good.args), multirun=good.multirun) == 1
    assert check_command(good.script, list(good.args), multirun=good.multirun, every_value=True) == 3
    (unknown,) = parse_line("python scripts/train.py env=reacher_easy train.stepz=3", "fake:2")
    with pytest.raises((ConfigCompositionException, ConfigAttributeError, ConfigKeyError)):
        check_command(unknown.script, list(unknown.args), multirun=unknown.multirun)
    (choice,) = parse_line("python scripts/train.py -m env=reacher_easy,nope", "fake:3")
    with pytest.raises(ConfigCompositionException, match="nope"):
        check_command(choice.script, list(choice.args), multirun=choice.multirun, every_value=True)
    (invalid,) = parse_line("python scripts/train.py train.lr=-1", "fake:4")
    with pytest.raises(ValueError, match="train.lr must be positive"):
        check_command(invalid.script, list(invalid.args), multirun=invalid.multirun)
