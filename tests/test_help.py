"""Every entry point and every subcommand answers --help with exit 0 and a usage line naming the command as it was
typed; a missing optional package is one line naming the extra that installs it. In process: the subcommands are
found from the argparse parsers themselves, so a new one is covered without editing this file."""

import argparse
import runpy
import sys
import warnings
from functools import partial

import py314_argparse
import pytest
from helpers import PYPROJECT, ROOT
from packaging.requirements import Requirement

from analysis import cli as analysis_cli
from rdr.commands import launch, render
from rdr.messages import extras
from rdr.tune import __main__ as tune_main


def subcommands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """The argv prefix of the parser and of every subcommand below it, at any depth."""
    found = [prefix]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found += subcommands(sub, (*prefix, name))
    return found


def run_module(module: str, argv: list[str]) -> None:
    """`python -m module ARGV` in this process (its __main__ may be imported already: runpy warns, harmlessly)."""
    sys.argv = [f"{module.replace('.', '/')}/__main__.py", *argv]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        runpy.run_module(module, run_name="__main__", alter_sys=False)


def run_launch_py(argv: list[str]) -> None:
    sys.argv = ["launch.py", *argv]
    runpy.run_path(str(ROOT / "launch.py"), run_name="__main__")


def run_console_script(main, script: str, argv: list[str]) -> None:
    sys.argv = [f"/venv/bin/{script}", *argv]
    raise SystemExit(main(argv) if main is not launch.train else main())


# (the command as typed, how to run it with an argv, its argparse parser or None for Hydra's own --help)
ENTRY_POINTS = [
    ("python launch.py", run_launch_py, None),
    ("rdr-train", partial(run_console_script, launch.train, "rdr-train"), None),
    ("rdr-analysis", partial(run_console_script, analysis_cli.main, "rdr-analysis"), analysis_cli._parser),
    ("python -m analysis", partial(run_module, "analysis"), analysis_cli._parser),
    ("rdr-render", partial(run_console_script, render.main, "rdr-render"), render.parser),
    ("python -m rdr.tune", partial(run_module, "rdr.tune"), tune_main.parser),
]
CASES = [(typed, run, sub) for typed, run, parser in ENTRY_POINTS
         for sub in (subcommands(parser()) if parser else [()])]


@pytest.mark.parametrize(("typed", "run", "sub"), CASES, ids=[" ".join((c[0], *c[2])) for c in CASES])
def test_every_command_answers_help(typed, run, sub, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # restored after the entry point replaces it
    with pytest.raises(SystemExit) as done:
        run([*sub, "--help"])
    out = capsys.readouterr().out
    assert done.value.code in (0, None), out
    if typed.endswith("launch.py") or typed == "rdr-train":  # Hydra's template: the app's usage, then the groups
        assert "rdr-train (or python launch.py in the clone)" in out and "== Config groups" in out
    else:
        assert out.startswith(f"usage: {' '.join((typed, *sub))} "), out[:200]


def test_every_help_string_survives_python_314s_check_and_formatting(monkeypatch):
    """Python 3.14 checks every help string when the argument is added; older ones %-format it at --help."""
    py314_argparse.install(partial(monkeypatch.setattr, raising=False))
    monkeypatch.setattr(argparse.ArgumentParser, "_check_help", py314_argparse.check_help, raising=False)
    for _, _, parser in ENTRY_POINTS:
        if parser:
            top = parser()
            for sub in subcommands(top):
                node = top
                for name in sub:
                    node = next(a for a in node._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
                assert node.format_help()


# ----- missing extras -------------------------------------------------------------------------------------------
def test_the_extras_table_matches_pyproject():
    optional = PYPROJECT["project"]["optional-dependencies"]
    for module, (package, extra) in extras.EXTRAS.items():
        assert package in {Requirement(r).name for r in optional[extra]}, (module, extra)


def tune_help(tmp_path):
    run_module("rdr.tune", ["--help"])


def tune_study(tmp_path):
    run_module("rdr.tune", ["--study", "s", f"run_root={tmp_path}"])


def analysis_tune(tmp_path):
    raise SystemExit(analysis_cli.main(["tune", str(tmp_path), "--out", str(tmp_path / "out")]))


def render_mp4(tmp_path):
    raise SystemExit(render.main([str(tmp_path), "--out", str(tmp_path / "run.mp4")]))


@pytest.mark.parametrize(("hidden", "command", "code", "says"), [
    ("optuna", tune_help, 0, "Needs the tune extra: pip install -e \".[tune]\""),
    ("optuna", tune_study, 2, "python -m rdr.tune needs the optuna package: pip install -e \".[tune]\""),
    ("sqlalchemy", tune_study, 2, "python -m rdr.tune needs the sqlalchemy package: pip install -e \".[tune]\""),
    ("optuna", analysis_tune, 1, "python -m analysis tune needs the optuna package: pip install -e \".[tune]\""),
    ("imageio_ffmpeg", render_mp4, 1, "writing .mp4 needs the imageio-ffmpeg package: pip install -e \".[render]\""),
])
def test_a_missing_extra_is_one_line_naming_it(hidden, command, code, says, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, hidden, None)  # import fails, find_spec finds nothing
    monkeypatch.setattr(sys, "argv", list(sys.argv))
    with pytest.raises(SystemExit) as done:
        command(tmp_path)
    printed = capsys.readouterr()
    assert done.value.code == code and says in printed.out + printed.err
    assert "Traceback" not in printed.err and list(tmp_path.iterdir()) == []  # nothing made
