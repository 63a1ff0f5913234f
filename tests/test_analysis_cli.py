"""python -m analysis: every subcommand on a small synthetic sweep, and its error messages."""

import io
import json
import subprocess
import sys

import pandas as pd
import pytest
from helpers import ROOT
from synthetic_runs import seed_values, write_run

from analysis.cli import main


@pytest.fixture
def sweep(tmp_path):
    """Table III's CAL rows on 2DNav-v1 (5 seeds), one failed and one running DARC run."""
    root = tmp_path / "runs" / "table3"
    for beta, mean in [(0.01, -17.0), (0.001, -8.0), (0.0001, -13.0)]:
        for seed, value in enumerate(seed_values(mean, 0.5)):
            write_run(root, "cal", "nav2d_v1", beta, seed, final=value)
    write_run(root, "darc", "ant_nav", 0.01, 0, final=None, status="failed", error="RuntimeError: CUDA OOM\nmore")
    write_run(root, "darc", "ant_nav", 0.01, 1, final=-20.0, status="running")
    return root


def test_table_markdown(sweep, capsys):
    assert main(["table", "3", str(sweep)]) == 0
    out = capsys.readouterr().out
    assert "| 0.001 (CAL) | **-8.000 ± 0.791**† | – (0/5) |" not in out  # empty cells show the dash only
    assert "| 0.001 (CAL) | **-8.000 ± 0.791**† | – |" in out
    assert "Not included, of this grid's runs: 1 failed, 1 running " in out


def test_table_csv_to_file_with_paper(sweep, tmp_path, capsys):
    out = tmp_path / "t3.csv"
    assert main(["table", "3", str(sweep), "--format", "csv", "--out", str(out), "--compare-paper"]) == 0
    frame = pd.read_csv(out)
    row = frame[(frame.row == "0.001 (CAL)") & (frame.env == "nav2d_v1")].iloc[0]
    assert (row["n"], row["mean"], row["paper_mean"]) == (5, -8.0, -7.960)
    assert row.delta_paper_std == pytest.approx((-8.0 + 7.960) / 0.648)
    assert "note:" in capsys.readouterr().err


def test_table_latex(sweep, capsys):
    assert main(["table", "3", str(sweep), "--format", "latex"]) == 0
    assert r"\mathbf{-8.000 \pm 0.791}^{\dagger}" in capsys.readouterr().out


def test_no_runs_is_an_error_that_says_where_it_looked(tmp_path, capsys):
    assert main(["table", "3", str(tmp_path / "nowhere")]) == 1
    assert "nowhere (does not exist)" in capsys.readouterr().err


def test_table_of_another_grid_says_what_it_found(sweep, capsys):
    assert main(["table", "1", str(sweep)]) == 1
    err = capsys.readouterr().err
    assert "table 1 needs:" in err and "cal on nav2d_v1: beta 0.0001, 0.001, 0.01; n_actors 2" in err


def test_status_counts_and_errors(sweep, tmp_path, capsys):
    assert main(["status", str(sweep)]) == 0
    out = capsys.readouterr().out
    assert "| cal | nav2d_v1 | 0.001 | 2 | 5 | 0 | 0 | 0 | 0 | 0 | 0-4 |" in out
    assert "| darc | ant_nav | 0.01 | 2 | 0 | 1 | 0 | 1 | 0 | 0 | 0-1 |" in out
    assert "17 runs: 15 completed, 1 running, 0 interrupted, 1 failed, 0 diverged, 0 pruned; 0 unreadable" in out
    assert "failed: " in out and "seed0: RuntimeError: CUDA OOM" in out and "more" not in out
    write_run(tmp_path / "one", "cal", "nav2d_v1", 0.0, 0, final=-1.0)
    assert main(["status", str(tmp_path / "one")]) == 0
    out = capsys.readouterr().out
    assert "\n1 run: 1 completed, 0 running, 0 interrupted, 0 failed, 0 diverged, 0 pruned; 0 unreadable run " \
           "directories skipped\n" in out
    assert "| 0 | 0 | seed 0 |" in out  # one seed: named, not a bare 0 that reads as a count


def test_status_gives_an_eta_from_the_unfinished_runs_rates(tmp_path, capsys):
    root = tmp_path / "eta"
    write_run(root, "cal", "nav2d_v1", 0.01, 0, final=-8.0)  # completed at 100 env steps/s
    write_run(root, "cal", "nav2d_v1", 0.01, 1, final=None, status="running")  # 500 of 1000 steps, no eval yet
    partial = write_run(root, "cal", "nav2d_v1", 0.01, 2, final=-8.0, status="running")
    evals = pd.read_csv(partial / "eval.csv")
    evals[evals.step <= 600].assign(env_steps_per_s=20.0).to_csv(partial / "eval.csv", index=False)
    assert main(["status", str(root)]) == 0
    # seed 1: 500 steps left at the cell's median rate 60 (of 100 and 20); seed 2: 400 at its own 20 -> 28.3 s
    assert ("ETA: 2 unfinished runs, 900 env steps left: 28 s of run time at their measured rates, "
            "about 14 s with the 2 running now in parallel") in capsys.readouterr().out


def test_summary_by(sweep, capsys):
    assert main(["summary", str(sweep), "--by", "algo,beta", "--format", "csv"]) == 0
    frame = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert list(frame.columns) == ["algo", "beta", "runs", "mean", "std", "min", "max"]
    assert frame.to_dict("list")["mean"] == [-13.0, -8.0, -17.0]
    assert set(frame["runs"]) == {5}
    assert main(["summary", str(sweep), "--by", "colour"]) == 1
    assert "cannot group by 'colour'" in capsys.readouterr().err


def test_aggregate_and_figure_write_their_outputs(tmp_path, capsys):
    root = tmp_path / "runs"
    for seed in range(3):
        write_run(root, "cal", "nav2d_v1", 0.0, seed, final=-14.0 + seed)
        write_run(root, "cal", "nav2d_v1", 0.001, seed, final=-8.0 + seed)
    assert main(["aggregate", "2", str(root), "--reps", "100"]) == 0
    out = capsys.readouterr().out
    assert "| CAL | 1 |" in out and "1.000 [1.000, 1.000] |" in out
    assert main(["figure", "5", str(root), "--out", str(tmp_path / "fig")]) == 0
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == ["fig5.pdf", "fig5.png"]
    assert main(["figure", "diversity", str(root), "--out", str(tmp_path / "fig")]) == 0
    assert (tmp_path / "fig" / "diversity_action_distance.pdf").exists()


def test_python_dash_m(sweep):
    done = subprocess.run([sys.executable, "-m", "analysis", "status", str(sweep)], capture_output=True, text=True)
    assert done.returncode == 0 and "15 completed" in done.stdout


# Imports every analysis module in turn (python -m analysis as --help runs it), then export's one composition and
# its read of a stored config, printing what each step brought in of the training side.
ANALYSIS_IMPORTS = """
import importlib, json, pkgutil, runpy, sys
from pathlib import Path

import analysis

RUN = Path(sys.argv[1])
TRAINING = ("rdr.algos", "torch")
brought = {}

def step(name, call):
    before = {m for m in TRAINING if m in sys.modules}
    call()
    brought[name] = sorted(m for m in TRAINING if m in sys.modules and m not in before)

def main_help():
    sys.argv = ["analysis", "--help"]
    try:
        runpy.run_module("analysis", run_name="__main__")
    except SystemExit:
        pass

for info in sorted(pkgutil.iter_modules(analysis.__path__), key=lambda m: m.name != "cli"):
    name = f"analysis.{info.name}"
    step(name, main_help if info.name == "__main__" else lambda: importlib.import_module(name))
from analysis.export import compose_logger, run_config
step("export's logger", lambda: compose_logger(["logger=[mlflow]"]))
step("export's stored config", lambda: run_config(RUN, compose_logger(["logger=[mlflow]"])))
print(json.dumps(brought))
"""


def test_no_analysis_command_imports_the_algorithms_or_torch():
    """The analysis reads records: importing any of its modules (analysis.cli first, as every command does), and
    export's composition of the logger and its read of a run's stored config, import neither rdr.algos nor torch.
    (torch comes in only where a file or a backend needs it: status reading a checkpoint, the TensorBoard sink.)"""
    run = min(p.parent for p in (ROOT / "tests" / "data" / "legacy_runs").rglob("result.json"))
    done = subprocess.run([sys.executable, "-c", ANALYSIS_IMPORTS, str(run)], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    brought = json.loads(done.stdout.splitlines()[-1])
    assert "analysis.cli" in brought and "analysis.export" in brought and "export's stored config" in brought
    assert {step: found for step, found in brought.items() if found} == {}
