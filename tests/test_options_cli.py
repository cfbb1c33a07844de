"""Every option is defined once: each field of each options dataclass is a flag of the commands
that use its stage, a config-file key and an environment variable, and all three set it."""

import dataclasses
import subprocess
import sys
import typing
from pathlib import Path

import click
import pytest

from cmapsfm.cli import flag_of, main, split_flags
from cmapsfm.core.errors import OptionsError
from cmapsfm.core.options import STAGES, resolve

ROOT = Path(__file__).resolve().parents[1]


def _commands(group: click.Group = main, prefix: tuple[str, ...] = ()):
    for name in group.list_commands(click.Context(group)):
        cmd = group.get_command(click.Context(group), name)
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


COMMANDS = list(_commands())
#: The stages whose options each command takes as flags (compare leaves out ``dense``: it
#: builds no dense model).
EXPECTED = {("frames",): ("frames",),
            ("enhance",): ("enhance", "input", "executor"), ("colormap", "list"): (),
            ("colormap", "apply"): ("colormap", "input", "executor"),
            ("colormap", "preview"): ("preview",),
            ("select-colormap",): ("select", "features", "input", "executor"),
            ("reconstruct",): ("reconstruct", "features", "input", "executor"),
            ("run",): ("reconstruct", "features", "input", "executor"),
            ("dense",): ("dense", "input", "executor"), ("export",): ("export",),
            ("scale",): ("scale", "executor"), ("ortho",): ("ortho",),
            ("change",): ("change", "executor"),
            ("report",): ("report",), ("simulate",): ("simulate", "executor"),
            ("compare",): ("compare", "reconstruct", "features", "input", "executor")}


#: Options that are valid only with others set too.
COMPANIONS = {("reconstruct", "loop_detection"): {"matcher": "sequential", "vocab_tree": "t.bin"},
              ("scale", "markers"): {"marker_size": 0.1},
              ("simulate", "changes"): {"site": "a"}, ("simulate", "shift"): {"site": "a"},
              ("scale", "crs"): {"gcp": "gcp.csv"}}


def _other_value(cls: type, field: dataclasses.Field, companions: dict):
    """A valid value of ``field`` other than its default (with ``companions`` set)."""
    hint = typing.get_type_hints(cls)[field.name]
    default = field.default
    if hint is bool:
        candidates = [not default]
    elif typing.get_origin(hint) is typing.Literal:
        candidates = [c for c in typing.get_args(hint) if c != default]
    elif hint is int:
        candidates = [default + 2, default + 1, default - 1, 16, 640]
    elif hint is float:
        candidates = [default + 0.5, default / 2, default * 2]
    else:
        candidates = ["original,enhanced", "PINHOLE", "x.png", "0,2000", "4X4_50",
                      "a.png:1,2 b.png:3,4 0.5"]
    for value in candidates:
        try:
            cls(**{**companions, field.name: value})
            return value
        except OptionsError:
            continue
    raise AssertionError(f"no valid non-default value for {cls.__name__}.{field.name}")


def test_every_command_takes_the_flags_of_its_stages():
    assert {path: getattr(cmd.callback, "__cmapsfm_stages__", ()) for path, cmd in COMMANDS} \
        == EXPECTED
    for stage in STAGES:  # every stage's options reach the command line somewhere
        assert any(stage in stages for stages in EXPECTED.values()), stage


@pytest.mark.parametrize("path, cmd", COMMANDS, ids=[" ".join(p) for p, _ in COMMANDS])
def test_flag_config_key_and_environment_variable_agree(path, cmd):
    """For every field: the flag parses into that field, and the flag, the config key and the
    environment variable each give the same non-default options."""
    stages = getattr(cmd.callback, "__cmapsfm_stages__", ())
    required = [f"{p.name}-value" for p in cmd.params
                if isinstance(p, click.Argument) and p.required]
    required += ["-w", "ws"] if any(p.name == "workspace" for p in cmd.params) else []
    spellings = [s for p in cmd.params for s in p.opts + p.secondary_opts]
    assert len(spellings) == len(set(spellings)), f"a flag is defined twice on {path}"
    for stage in stages:
        cls = STAGES[stage]
        for field in dataclasses.fields(cls):
            if path == ("compare",) and f"{stage}.{field.name}" == "reconstruct.dense":
                continue
            companions = COMPANIONS.get((stage, field.name), {})
            values = {**companions, field.name: _other_value(cls, field, companions)}
            args, environ = [], {}
            for key, value in values.items():
                spec = next(f for f in dataclasses.fields(cls) if f.name == key)
                long = flag_of(stage, spec)[0]
                if isinstance(value, bool):
                    args.append(long if value else f"--no-{long[2:]}")
                else:  # a flag of several words takes them apart
                    args += [long, *str(value).split(" ", spec.metadata["nargs"] - 1)]
                environ[f"CMAPSFM_{stage.upper()}_{key.upper()}"] = \
                    str(value).lower() if isinstance(value, bool) else str(value)
            ctx = cmd.make_context(path[-1], [*required, *args])
            flags, _ = split_flags(ctx.params)
            from_flag = resolve(stage, None, flags.get(stage), environ={})
            from_config = resolve(stage, {stage: values}, environ={})
            from_env = resolve(stage, None, environ=environ)
            assert from_flag == from_config == from_env != cls(), (path, stage, field.name)
            help_text = next(p.help for p in cmd.params if p.name == f"{stage}__{field.name}")
            assert field.metadata["help"] in help_text


def test_unknown_config_key_and_environment_variable_are_errors():
    with pytest.raises(OptionsError, match="unknown option 'jobs' in config \\[enhance\\]"):
        resolve("enhance", {"enhance": {"jobs": 2}}, environ={})
    with pytest.raises(OptionsError, match="CMAPSFM_SELECT_JOBS"):
        resolve("select", None, environ={"CMAPSFM_SELECT_JOBS": "2"})


def test_jobs_is_read_once_for_every_stage():
    """``jobs`` is the executor's: no stage has its own copy to drift from it."""
    for stage, cls in STAGES.items():
        names = {f.name for f in dataclasses.fields(cls)}
        assert ("jobs" in names) == (stage == "executor"), stage


def test_cli_reference_is_current():
    """docs/cli.md is generated from the commands; regenerate it when they change."""
    done = subprocess.run([sys.executable, str(ROOT / "docs" / "make_cli_reference.py"),
                           "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_help_lists_the_workspace_first_and_each_flag_under_its_config_table():
    from click.testing import CliRunner

    text = CliRunner().invoke(main, ["run", "--help"]).output
    sections: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        if line.endswith(":") and not line.startswith(" "):
            current = line
            sections[current] = []
        elif current and line.startswith("  -"):
            sections[current].append(line.split()[0].rstrip(","))
    assert sections["Options:"][0] == "-w"
    for stage in ("reconstruct", "features", "input", "executor"):
        title = next(t for t in sections if t.startswith(f"{stage.capitalize()} options"))
        assert f"config [{stage}]" in title and f"CMAPSFM_{stage.upper()}_*" in title
        for f in dataclasses.fields(STAGES[stage]):
            if f.name != "jobs" or stage == "executor":
                assert flag_of(stage, f)[-1] in sections[title] or \
                    flag_of(stage, f)[0] in sections[title], (stage, f.name)
