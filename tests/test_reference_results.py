"""The committed reference reproduction (results/reference/): its page is what its records give, byte for byte,
every record is complete and passes its digests, and (slow) a committed run trained again at HEAD gives the same
evaluations bit for bit."""

import json
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from helpers import ROOT

from analysis.cli import main
from analysis.publish import PUBLISHED, vouched_published
from rdr.storage.digests import completed_run_problems
from rdr.storage.records import run_dirs_under
from rdr.storage.run_record import as_record

RESULTS = ROOT / "results" / "reference"
RECORDS = RESULTS / "records"
RERUN_CELLS = {  # the cheapest cell, and one with RDR's term and the multi-actor diagnostics in its eval.csv
    ("td3", "0", 2): RECORDS / "reference" / "demo" / "td3" / "nav2d_v2" / "beta0.0-n1" / "seed2",
    ("darc", "0.001", 0): RECORDS / "reference" / "demo" / "darc" / "nav2d_v2" / "beta0.001-n2" / "seed0"}


def test_page_is_what_the_records_give(tmp_path, monkeypatch):
    copy = tmp_path / "results" / "reference"
    shutil.copytree(RESULTS, copy)
    (copy / "README.md").unlink()
    monkeypatch.chdir(tmp_path)  # the page names its roots as given, relative to the repository root
    assert main(["report", "results/reference/records", "--out", "results/reference"]) == 0
    numbers = sorted(p.name for p in RESULTS.glob("*.csv"))
    assert numbers == sorted(p.name for p in copy.glob("*.csv")) and "cells.csv" in numbers
    for name in ["README.md", *numbers]:  # the figures' PNGs are left out: their pixels follow the font library
        assert (copy / name).read_bytes() == (RESULTS / name).read_bytes(), (
            f"results/reference/{name} is not what its records give: regenerate the page with "
            "python -m analysis report results/reference/records --out results/reference")


def test_records_are_complete_and_pass_their_digests():
    runs = run_dirs_under([RECORDS])
    assert runs, "no committed record"
    for run in runs:
        record = json.loads((run / "result.json").read_text())
        assert record["status"] == "completed", run
        assert record["git_dirty"] is False and record["git_commit"], run  # trained from committed code
        assert all((run / name).is_file() for name in PUBLISHED), run
        published = vouched_published(as_record(record))
        assert {"eval.csv", "train.csv"} <= set(published), run
        assert completed_run_problems(run, as_record(record), only=published) == [], run


TIMING = ["wall_time_s", "env_steps_per_s"]  # the only columns of eval.csv that the machine, not the seed, sets


def _evaluations(run_dir):
    """eval.csv as text (it keeps every float's digits): returns, each actor's, the diversity diagnostics."""
    return pd.read_csv(run_dir / "eval.csv", dtype=str).drop(columns=TIMING)


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "beta", "seed"), list(RERUN_CELLS))
def test_a_committed_run_trained_again_gives_its_returns_bit_for_bit(tmp_path, algo, beta, seed):
    committed_dir = RERUN_CELLS[algo, beta, seed]
    committed = json.loads((committed_dir / "result.json").read_text())
    subprocess.run([sys.executable, "launch.py", "experiment=reference", f"algo={algo}", f"beta={beta}",
                    f"seed={seed}", "threads=1", "progress=false", f"run_root={tmp_path}"], cwd=ROOT, check=True,
                   timeout=1800)
    (again,) = run_dirs_under([tmp_path])
    assert again.relative_to(tmp_path) == committed_dir.relative_to(RECORDS)
    pd.testing.assert_frame_equal(_evaluations(again), _evaluations(committed_dir))
    assert json.loads((again / "result.json").read_text())["final_return"] == committed["final_return"]


def test_reference_preset_is_the_published_sweep_and_a_cell_command_runs_that_cell():
    from analysis.sweep_plan import read_plans

    (plan,) = read_plans([RECORDS])
    assert plan.command == ("experiment=reference", "launcher=local", "progress=false")
    cells = plan.seeds
    assert len(plan.jobs) == 50 and all(seeds == ["0", "1", "2", "3", "4"] for seeds in cells.values())
    assert {tuple(dict(cell).values()) for cell in cells} == {
        *((algo, beta) for algo in ("darc", "cal") for beta in ("0", "0.0001", "0.001", "0.01")),
        ("td3", "0"), ("sac", "0")}
    command = plan.rerun_command((("algo", "darc"), ("beta", "0.001"))).split()[2:]  # after "python launch.py"
    dry = subprocess.run([sys.executable, "launch.py", *command, "hydra.sweeper.dry_run=true", "run_root=unused"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300, check=True).stdout
    jobs = [line for line in dry.splitlines() if "/nav2d_v2/" in line]
    assert dry.startswith("dry run: 5 jobs") and all("/demo/darc/nav2d_v2/beta0.001-n2/seed" in j for j in jobs)
