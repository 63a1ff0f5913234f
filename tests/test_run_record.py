"""rdr/storage/run_record.py: the one list of run statuses (every writer and reader of result.json's status uses it, and
a record holds the same bytes as when statuses were plain strings) and the one final-window rule."""

import json
import math
import shutil

import pandas as pd
from helpers import ROOT

from analysis.report_page import REMEDIES
from analysis.rescoring import UNSCORED
from analysis.runs import STATUSES, load_runs, recompute_final_return
from rdr.recording import tracking
from rdr.storage.digests import completed_run_problems, vouched_files
from rdr.storage.records import RunDirectory
from rdr.storage.run_record import Status, final_return

LEGACY = ROOT / "tests" / "data" / "legacy_runs"


def test_a_record_written_with_a_status_member_is_the_same_bytes_as_with_its_string(tmp_path):
    for status in Status:
        (tmp_path / "member").mkdir(exist_ok=True)
        (tmp_path / "string").mkdir(exist_ok=True)
        record = {"status": status, "attempts": [{"status": status}], "final_return": None}
        RunDirectory(tmp_path / "member").write_result(record)
        RunDirectory(tmp_path / "string").write_result({**record, "status": status.value,
                                                        "attempts": [{"status": status.value}]})
        assert (tmp_path / "member" / "result.json").read_bytes() == (tmp_path / "string" / "result.json").read_bytes()
        assert f"{status}" == str(status) == status.value == status  # messages say the word, as they did


def test_the_status_table_keeps_its_columns_in_their_order():
    assert STATUSES == ("completed", "running", "interrupted", "failed", "diverged", "pruned")


def test_every_way_a_run_ends_has_a_tracker_status_and_every_unfinished_one_a_remedy():
    assert set(tracking.MLFLOW_STATUS) == set(Status) - {Status.RUNNING}
    assert set(REMEDIES) == set(Status) - {Status.COMPLETED} | {UNSCORED}


def test_the_final_return_is_the_mean_of_the_evaluations_after_the_windows_start():
    rows = [(100, 1.0), (200, 2.0), (300, 4.0)]
    assert final_return(rows, total_steps=300, final_window=200) == 3.0  # step 100 is the start: not in it
    assert final_return(rows, total_steps=300, final_window=201) == 7 / 3
    assert math.isnan(final_return(rows, total_steps=400, final_window=50))  # no evaluation in the window
    assert math.isnan(final_return([*rows, (300, math.nan)], total_steps=300, final_window=200))


def test_every_reader_gives_the_legacy_runs_final_return_bit_for_bit(tmp_path):
    """The analysis (analysis.runs, hence rescoring) and the check of a record against its files (rdr.storage.digests:
    here on copies whose records vouch for their files, as a completed run's does now) recompute, from eval.csv, the
    very float the old code recorded; one ulp off is a changed record."""
    completed = [path.parent for path in sorted(LEGACY.rglob("result.json"))
                 if json.loads(path.read_text())["status"] == Status.COMPLETED]
    assert len(completed) >= 5
    runs = {run.path: run for run in load_runs([LEGACY]).runs}
    for k, run_dir in enumerate(completed):
        record = json.loads((run_dir / "result.json").read_text())
        budget = record["config"]["budget"]
        evals = pd.read_csv(run_dir / "eval.csv")
        assert recompute_final_return(evals, budget["total_steps"], budget["final_window"]) == record["final_return"]
        assert runs[run_dir].final_return == record["final_return"]
        copy = shutil.copytree(run_dir, tmp_path / str(k))
        record.update(vouched_files(copy))  # the files' digests and the digest of those, as a completed record
        assert completed_run_problems(copy, record) == []
        record["final_return"] = math.nextafter(record["final_return"], math.inf)
        (problem,) = completed_run_problems(copy, record)
        assert "the record was changed after the run wrote it" in problem
