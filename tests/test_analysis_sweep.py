"""A real 2-value `algo.nu` sweep through `launch.py -m`, and every analysis command on it.

The sweep (2 DARC runs on 2DNav-v1, 200 steps, 8-unit networks) is launched once per module. Copies of
one of its runs, with an edited identity, check the rules for keys that older runs lack.
"""

import hashlib
import io
import json
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from helpers import ROOT, SMOKE

from analysis.cells import cell_of, varying_keys
from analysis.cli import main
from analysis.runs import load_runs

NUS = (0.05, 0.1)
TINY_SWEEP = [*SMOKE, "budget.total_steps=200", "env.max_episode_steps=50", "progress=false"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    cmd = [sys.executable, "launch.py", "-m", "algo=darc", "env=nav2d_v1", "beta=0.001",
           f"algo.nu={','.join(map(str, NUS))}", "seed=0", *TINY_SWEEP, f"run_root={root}", "sweep=nu"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return root / "nu"


def _digest(root):
    """Every file under root, with its bytes and mtime: what no analysis command may change."""
    digest = {}
    for path in sorted(root.rglob("*")):
        if path.is_file():
            digest[str(path.relative_to(root))] = (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime)
    return digest


def test_the_two_nu_values_are_two_cells_that_no_table_merges(sweep, capsys):
    runset = load_runs([sweep])
    assert len(runset.runs) == 2 and runset.warnings == []
    assert varying_keys(runset.runs) == ["algo.nu"]
    assert sorted(r.identity["algo.nu"] for r in runset.runs) == list(NUS)
    assert len({cell_of(r) for r in runset.runs}) == 2

    assert main(["summary", str(sweep), "--by", "algo.name,env.name,beta,algo.nu", "--format", "csv"]) == 0
    frame = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert list(frame.columns) == ["algo.name", "env.name", "beta", "algo.nu", "runs", "mean", "std", "min", "max"]
    finals = {r.identity["algo.nu"]: r.final_return for r in runset.runs}
    assert dict(zip(frame["algo.nu"], frame["mean"], strict=True)) == pytest.approx(finals)

    assert main(["status", str(sweep)]) == 0  # the default keys, and algo.nu added because the runs differ in it
    captured = capsys.readouterr()
    assert "| algo | env | beta | n_actors | algo.nu | completed |" in captured.out
    assert "note: also grouped by algo.nu" in captured.err

    # Table III's "0.001 (DARC)" on 2DNav-v1 is this cell, but at two values of nu: reported, not merged.
    assert main(["table", "3", str(sweep)]) == 1
    err = capsys.readouterr().err
    assert "holds runs of different configurations" in err and "algo.nu: 0.05 (1 runs" in err and "0.1 (1 runs" in err


def test_curves_of_the_sweep_name_each_cell(sweep, tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["curves", str(sweep), "--by", "algo,beta,algo.nu", "--out", str(out), "--reps", "50"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "curves_return_mean.csv", "curves_return_mean.pdf", "curves_return_mean.png"
    ]
    frame = pd.read_csv(out / "curves_return_mean.csv")
    for run in load_runs([sweep]).runs:
        cell = frame[frame["cell"] == f"algo=darc, beta=0.001, algo.nu={run.identity['algo.nu']:g}"]
        evals = pd.read_csv(run.path / "eval.csv")
        assert list(cell["step"]) == list(evals["step"]) and set(cell["panel"]) == {"2DNav-v1"}
        # One seed: the mean is the run's curve and the bootstrap band collapses onto it.
        assert list(cell["mean"]) == pytest.approx(list(evals["return_mean"]))
        assert list(cell["low"]) == pytest.approx(list(evals["return_mean"]))
    assert main(["curves", str(sweep), "--column", "phi_cosine", "--out", str(out), "--reps", "20"]) == 0


def test_no_analysis_command_writes_into_a_run_directory(sweep, tmp_path):
    before = _digest(sweep)
    out = str(tmp_path / "out")
    commands = [
        ["status", str(sweep)],
        ["summary", str(sweep), "--by", "algo.nu"],
        ["table", "2", str(sweep)],
        ["aggregate", "2", str(sweep), "--reps", "20"],
        ["curves", str(sweep), "--out", out, "--reps", "20"],
        ["figure", "diversity", str(sweep), "--out", out],
        ["figure", "profile", "sweep", str(sweep), "--by", "algo.nu", "--out", out, "--reps", "20"],
        ["figure", "intervals", "sweep", str(sweep), "--by", "algo.nu", "--out", out, "--reps", "20"],
        ["figure", "improvement", "sweep", str(sweep), "--by", "algo.nu", "--baseline", "algo.nu=0.05",
         "--out", out, "--reps", "20"],
    ]
    for command in commands:
        main(command)
    run_dir = next(sweep.rglob("result.json")).parent
    assert main(["curves", str(sweep), "--out", str(run_dir / "figs")]) == 1  # refused: inside a run directory
    assert _digest(sweep) == before
    assert not (run_dir / "figs").exists()


def _copy(run_dir, dest, seed, edit):
    """A copy of a real run as another seed, its identity (and the config it is made from) edited."""
    shutil.copytree(run_dir, dest)
    result = json.loads((dest / "result.json").read_text())
    result["seed"] = result["identity"]["seed"] = result["config"]["seed"] = seed
    edit(result["identity"])
    edit(result["config"])
    (dest / "result.json").write_text(json.dumps(result))


def test_keys_older_runs_lack_follow_the_documented_rules(sweep, tmp_path):
    run_dir = next(p.parent for p in sweep.rglob("result.json") if "algo.nu=0.05" in str(p))
    _copy(run_dir, tmp_path / "retired", 1, lambda i: i["budget"].update(log_every=250))  # older runs stored it
    _copy(run_dir, tmp_path / "compile", 2, lambda i: i.update(compile=False))  # absent means False
    _copy(run_dir, tmp_path / "sweep", 3, lambda i: i.update(sweep="other"))  # the directory's name only
    _copy(run_dir, tmp_path / "cpu", 4, lambda i: i.update(device_type="cpu"))  # absent means cpu
    _copy(run_dir, tmp_path / "cuda", 5, lambda i: i.update(device_type="cuda"))  # another device type
    _copy(run_dir, tmp_path / "new_key", 6, lambda i: i.update(new_option=1))  # no rule: a difference
    runs = load_runs([tmp_path, run_dir]).runs
    by_name = {r.path.name: r for r in runs}
    same = {cell_of(by_name[name]) for name in ("retired", "compile", "sweep", "cpu", run_dir.name)}
    assert len(same) == 1 and not {cell_of(by_name["cuda"]), cell_of(by_name["new_key"])} & same
    assert varying_keys(runs) == ["device_type", "new_option"]
