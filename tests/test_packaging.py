"""Packaging: what pyproject.toml installs (packages, configs, console scripts, dependencies, licence), the
`--help` of rdr-train, and the Python 3.14 shim for hydra's argument parser (rdr/commands/hydra_compat.py)."""

import argparse
import ast
import os
import subprocess
import sys
import time
from functools import partial
from importlib import import_module, metadata

import py314_argparse
import pytest
from helpers import CONF, PYPROJECT, ROOT
from packaging.requirements import Requirement

from rdr.commands import hydra_compat, launch
from rdr.config.confhelp import GROUPS, description

SOURCES = ["rdr", "analysis", "hydra_plugins", "launch.py"]


def folders(top, name: str) -> set[str]:
    """`name` and the dotted names of every folder below `top` (what Python can import as a package)."""
    below = {".".join(p.relative_to(top).parts) for p in top.rglob("*") if p.is_dir() and p.name != "__pycache__"}
    return {name} | {f"{name}.{dotted}" for dotted in below}


def test_every_package_folder_is_installed_and_conf_as_rdr_conf():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    expected = folders(CONF, "rdr_conf") | {p for top in SOURCES[:3] for p in folders(ROOT / top, top)}
    assert listed == expected
    assert PYPROJECT["tool"]["setuptools"]["package-dir"] == {"rdr_conf": "conf"}


def imported_modules() -> set[str]:
    names = set()
    for top in SOURCES:
        path = ROOT / top
        for file in path.rglob("*.py") if path.is_dir() else [path]:
            for node in ast.walk(ast.parse(file.read_text())):
                if isinstance(node, ast.Import):
                    names |= {alias.name.split(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    names.add(node.module.split(".")[0])
    return names


def test_every_dependency_is_imported_or_used_by_a_launcher_config():
    launchers = {"hydra-joblib-launcher": "joblib", "hydra-submitit-launcher": "submitit_local"}
    used_by_conf = "\n".join(p.read_text() for p in (CONF / "launcher").glob("*.yaml"))
    provides = {}
    for module, dists in metadata.packages_distributions().items():
        for dist in dists:
            provides.setdefault(dist.lower(), set()).add(module)
    imported = imported_modules()
    for line in PYPROJECT["project"]["dependencies"]:
        name = Requirement(line).name.lower()
        if name in launchers:
            assert f"override /hydra/launcher: {launchers[name]}" in used_by_conf, name
        else:
            assert provides[name] & imported, f"{name} is declared but nothing imports it"
    extras = [line for group in PYPROJECT["project"]["optional-dependencies"].values() for line in group]
    declared = {Requirement(line).name.lower() for line in [*PYPROJECT["project"]["dependencies"], *extras]}
    third_party = imported - set(sys.stdlib_module_names) - {"rdr", "analysis", "hydra_plugins"}
    for module in third_party:  # and every import is declared
        assert {d.lower() for d in metadata.packages_distributions()[module]} & declared, module


def test_the_licence_file_matches_pyproject():
    assert PYPROJECT["project"]["license"] == "MIT" and PYPROJECT["project"]["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License\n")


def test_torch_requirement_keeps_a_newer_installed_torch():
    (torch_line,) = [d for d in PYPROJECT["project"]["dependencies"] if Requirement(d).name == "torch"]
    spec = Requirement(torch_line).specifier
    assert spec.contains("2.13.0") and spec.contains("2.14.0") and spec.contains("3.0.0")
    assert "pip install torch==2.13.0 -e ." in (ROOT / "README.md").read_text()  # CPU wheel by the README


def test_console_scripts_point_at_the_entry_points():
    scripts = PYPROJECT["project"]["scripts"]
    assert set(scripts) == {"rdr-train", "rdr-analysis", "rdr-render"}
    for target in scripts.values():
        module, name = target.split(":")
        assert callable(getattr(import_module(module), name))


def test_help_lists_every_option_with_its_description_and_hides_the_internals(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["rdr-train", "--help"])
    with pytest.raises(SystemExit) as done:
        launch.train()  # the packaged configs: pkg://rdr_conf
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "_schema" not in out and "algo_env" not in out
    for group, title in GROUPS:
        folder = CONF / group
        if not folder.is_dir():
            continue
        assert f"{title} ({group}=):" in out
        for option in folder.glob("*.yaml"):
            words = description(option.read_text()).split()
            assert words and any(line.split()[:3] == [option.stem, *words[:2]] for line in out.splitlines()), option
    assert "hydra.sweeper.dry_run=true" in out and "beta: 0.001" in out  # the usage and the defaults


def test_description_is_the_first_sentence_after_hydra_directives():
    text = "# @package _global_\n# Table I, the MuJoCo tasks (Lyu et al. 2022): 280 runs. More here.\n#   example\n"
    assert description(text) == "Table I, the MuJoCo tasks (Lyu et al. 2022): 280 runs."
    assert description("# one\n# two. Three\nkey: 1\n") == "one two."
    assert description("key: 1\n# late comment\n") == ""


# ----- Python 3.14 ------------------------------------------------------------------------------------------
@pytest.fixture
def argparse_of_python_314(monkeypatch):
    py314_argparse.install(partial(monkeypatch.setattr, raising=False))
    monkeypatch.setattr(argparse.ArgumentParser, "_check_help", py314_argparse.check_help, raising=False)


def test_the_reproduced_check_rejects_a_help_that_is_not_a_string(argparse_of_python_314):
    class Lazy:
        def __repr__(self) -> str:
            return "lazy help"

    parser = argparse.ArgumentParser()
    parser.add_argument("--fine", help="a plain help string, 100%% fine")
    with pytest.raises(ValueError, match="badly formed help string"):
        parser.add_argument("--lazy", help=Lazy())
    with pytest.raises(ValueError, match="badly formed help string"):
        parser.add_argument("--bad", help="a stray %z")


def test_the_shim_lets_hydras_parser_build_and_still_checks_strings(argparse_of_python_314):
    from hydra._internal.utils import get_args_parser

    broken = not hydra_compat.hydra_parser_builds()  # hydra-core 1.3.8: broken; a fixed release: not
    assert hydra_compat.allow_lazy_help() == broken
    assert "--shell-completion" in get_args_parser()._option_string_actions
    assert not hydra_compat.allow_lazy_help()  # installed once
    with pytest.raises(ValueError, match="badly formed help string"):
        argparse.ArgumentParser().add_argument("--bad", help="a stray %z")


def test_the_shim_does_nothing_where_argparse_has_no_check(monkeypatch):
    for cls in (argparse.ArgumentParser, argparse._ActionsContainer):  # as on Python <= 3.13
        monkeypatch.delattr(cls, "_check_help", raising=False)
    assert not hydra_compat.allow_lazy_help() and not hasattr(argparse.ArgumentParser, "_check_help")


def test_a_dry_run_without_multirun_is_refused_before_hydra_starts(monkeypatch):
    assert launch.dry_run_without_multirun(["experiment=table1", "hydra.sweeper.dry_run=true"])
    assert not launch.dry_run_without_multirun(["-m", "experiment=table1", "hydra.sweeper.dry_run=true"])
    assert not launch.dry_run_without_multirun(["hydra.mode=MULTIRUN", "hydra.sweeper.dry_run=true"])
    assert not launch.dry_run_without_multirun(["hydra.sweeper.dry_run=false"])
    monkeypatch.setattr(sys, "argv", ["rdr-train", "hydra.sweeper.dry_run=true"])
    with pytest.raises(SystemExit, match="add -m"):
        launch.train()


# ----- a wheel, installed into a fresh virtual environment -----------------------------------------------------
@pytest.mark.slow
def test_a_wheel_installed_outside_the_clone_trains(tmp_path):
    """`pip wheel .`, then `pip install torch==2.13.0 WHEEL` into a new venv (every dependency from the pip
    cache or the index, as a user gets them), then rdr-train, rdr-analysis and rdr-render --help from a folder
    outside the clone."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", tmp_path / "dist", ROOT],
                   check=True, timeout=600)
    (wheel,) = (tmp_path / "dist").glob("rdr_platform-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", venv], check=True, timeout=300)
    subprocess.run([venv / "bin/pip", "install", "-q", "torch==2.13.0", wheel], check=True, timeout=1200)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    done = subprocess.run([venv / "bin/rdr-train", "budget=smoke", "algo.hidden=[8]", "algo.batch_size=8",
                           "threads=1", "progress=false", f"run_root={outside / 'runs'}"],
                          cwd=outside, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "final return" in done.stdout and str(ROOT) not in done.stdout
    (result,) = (outside / "runs").rglob("result.json")
    assert '"status": "completed"' in result.read_text()
    for script in ("rdr-analysis", "rdr-render"):
        assert subprocess.run([venv / "bin" / script, "--help"], capture_output=True, timeout=300).returncode == 0
    print(f"wheel, fresh venv, install and a smoke run: {time.perf_counter() - start:.0f} s")


def test_ci_runs_the_readmes_test_command_after_installing_the_renderer():
    readme = (ROOT / "README.md").read_text()
    command = next(line.strip() for line in readme.splitlines() if line.strip().startswith("pip install")
                   and "[test]" in line and "pytest" in line)
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert command in ci and ci.index(command) > ci.index("apt-get update -qq && apt-get install -y -qq libosmesa6 "
                                                          ">/dev/null")


@pytest.mark.parametrize(("ci", "has", "code", "says"), [
    ("true", True, 1, "Python 3.99: only 1 GB free on this disk, 12 needed: CI=true, so this is a failure"),
    ("", True, 0, "Python 3.99: only 1 GB free on this disk, 12 needed, skipped"),
    ("true", False, 0, "Python 3.99: not on this machine"),  # a version the image lacks: named, not a failure
])
def test_ci_pythons_fails_a_skip_under_ci_unless_the_image_lacks_the_version(tmp_path, ci, has, code, says):
    """.ci/pythons with a stub interpreter in a pyenv tree and a `df` that reports 1 GB free: it stops before
    installing anything, and under CI=true that skip fails the check."""
    if has:
        stub = tmp_path / "pyenv" / "versions" / "3.99.0" / "bin" / "python3.99"
        stub.parent.mkdir(parents=True)
        stub.write_text("#!/bin/sh\nexit 1\n")
        stub.chmod(0o755)
    df = tmp_path / "bin" / "df"
    df.parent.mkdir()
    df.write_text("#!/bin/sh\necho 'Filesystem 1024-blocks Used Available Capacity Mounted on'\n"
                  "echo 'fake 2097152 1048576 1048576 50% /'\n")
    df.chmod(0o755)
    env = {**os.environ, "CI": ci, "PYENV_ROOT": str(tmp_path / "pyenv"), "PATH": f"{df.parent}:{os.environ['PATH']}"}
    done = subprocess.run(["bash", ROOT / ".ci" / "pythons", "3.99"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert (done.returncode, says in done.stdout + done.stderr) == (code, True), done.stdout + done.stderr
    assert not (ROOT / ".venvs" / "py3.99").exists()


def test_ci_also_runs_the_oldest_python_that_requires_python_admits_after_the_readmes_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    readme_command = next(i for i, line in enumerate(ci) if line.startswith("pip install") and "pytest" in line)
    (others,) = [i for i, line in enumerate(ci) if line.startswith("bash .ci/pythons")]
    oldest = PYPROJECT["project"]["requires-python"].removeprefix(">=")
    assert others > readme_command and ci[others].split()[2:] == [oldest, "3.13"]
