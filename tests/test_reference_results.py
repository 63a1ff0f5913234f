"""The committed reference reproduction (results/reference/): its page is what its records give, byte for byte,
every record is complete and passes its digests, and (slow) a committed run trained again at HEAD gives the same
returns bit for bit."""

import json
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from helpers import ROOT

from analysis.cli import main
from analysis.publish import PUBLISHED, vouched_published
from rdr.digests import completed_run_problems
from rdr.records import run_dirs_under

RESULTS = ROOT / "results" / "reference"
RECORDS = RESULTS / "records"
RERUN_CELL = RECORDS / "reference" / "demo" / "td3" / "nav2d_v2" / "beta0.0-n1" / "seed2"


def test_page_is_what_the_records_give(tmp_path, monkeypatch):
    copy = tmp_path / "results" / "reference"
    shutil.copytree(RESULTS, copy)
    (copy / "README.md").unlink()
    monkeypatch.chdir(tmp_path)  # the page names its roots as given, relative to the repository root
    assert main(["report", "results/reference/records", "--out", "results/reference"]) == 0
    assert (copy / "README.md").read_bytes() == (RESULTS / "README.md").read_bytes(), (
        "results/reference/README.md is not what its records give: regenerate it with "
        "python -m analysis report results/reference/records --out results/reference")


def test_records_are_complete_and_pass_their_digests():
    runs = run_dirs_under([RECORDS])
    assert runs, "no committed record"
    for run in runs:
        record = json.loads((run / "result.json").read_text())
        assert record["status"] == "completed", run
        assert record["git_dirty"] is False and record["git_commit"], run  # trained from committed code
        assert all((run / name).is_file() for name in PUBLISHED), run
        published = vouched_published(record)
        assert {"eval.csv", "train.csv"} <= set(published), run
        assert completed_run_problems(run, record, only=published) == [], run


def _returns(run_dir):
    evals = pd.read_csv(run_dir / "eval.csv", dtype=str)  # as text: the CSV keeps every float's digits
    return evals[["step", *(c for c in evals.columns if c.startswith("return_"))]]


@pytest.mark.slow
def test_a_committed_run_trained_again_gives_its_returns_bit_for_bit(tmp_path):
    committed = json.loads((RERUN_CELL / "result.json").read_text())
    subprocess.run([sys.executable, "launch.py", "experiment=reference", "algo=td3", "beta=0", "seed=2", "threads=1",
                    "progress=false", f"run_root={tmp_path}"], cwd=ROOT, check=True, timeout=1800)
    (again,) = run_dirs_under([tmp_path])
    assert again.relative_to(tmp_path) == RERUN_CELL.relative_to(RECORDS)
    pd.testing.assert_frame_equal(_returns(again), _returns(RERUN_CELL))
    assert json.loads((again / "result.json").read_text())["final_return"] == committed["final_return"]
