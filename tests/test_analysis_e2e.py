"""End to end: a tiny Table III grid through launch.py, then `python -m analysis table 3` on it.

Slow (minutes on a 2-core CPU): run with `pytest -m slow tests/test_analysis_e2e.py`.
"""

import io
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from analysis.grids import TABLES
from analysis.runs import load_runs

ROOT = Path(__file__).resolve().parents[1]
# One seed on 2DNav-v1 of Table III's grid (6 runs), each 300 steps with 50 updates.
TINY = [
    "seed=0",
    "env=nav2d_v1",
    "budget=smoke",
    "budget.total_steps=300",
    "budget.start_steps=250",
    "budget.eval_every=150",
    "budget.final_window=150",
    "budget.checkpoint_every=300",
    "progress=false",
]


@pytest.mark.slow
def test_table3_from_a_launched_sweep(tmp_path):
    launch = [sys.executable, "launch.py", "-m", "experiment=table3", f"run_root={tmp_path}", *TINY]
    subprocess.run(launch, cwd=ROOT, check=True, capture_output=True, timeout=1800)
    runset = load_runs([tmp_path / "table3"])
    completed = [r for r in runset.runs if r.status == "completed"]
    assert len(completed) == 6
    assert runset.skipped == [] and runset.warnings == []  # result.json's final_return agrees with eval.csv
    done = subprocess.run(
        [sys.executable, "-m", "analysis", "table", "3", str(tmp_path / "table3"), "--format", "csv"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    )
    frame = pd.read_csv(io.StringIO(done.stdout))
    assert len(frame) == len(TABLES[3].rows) * len(TABLES[3].envs)
    assert frame.groupby("env")["n"].sum().to_dict() == {"ant_nav": 0, "nav2d_v1": 6}
    finals = {(r.algo, r.beta): r.final_return for r in completed}
    for row in frame[frame.env == "nav2d_v1"].itertuples():
        assert row.mean == pytest.approx(finals[(row.algo, row.beta)])
