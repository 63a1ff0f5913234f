"""rdr/storage/run_record.py: the one typed run record (result.json is written and read only as a RunRecord, and a
record read and written again is the same bytes), the one migration step of older records, the one list of run
statuses (a record holds the same bytes as when statuses were plain strings) and the one final-window rule."""

import json
import math
import shutil
from dataclasses import fields, replace
from pathlib import Path

import pandas as pd
import pytest
from helpers import ROOT, compose_config

from analysis.report_page import REMEDIES
from analysis.rescoring import UNSCORED
from analysis.runs import STATUSES, load_runs, recompute_final_return
from rdr.recording import tracking
from rdr.run import lifecycle
from rdr.storage import attempts
from rdr.storage.digests import completed_run_problems, vouched_files
from rdr.storage.records import RunDirectory, RunRecordUnreadable, read_record
from rdr.storage.run_record import Attempt, ResumedFrom, RunRecord, Status, as_record, final_return, migrated

LEGACY = ROOT / "tests" / "data" / "legacy_runs"
STORED = sorted([*LEGACY.rglob("result.json"), *(ROOT / "results" / "reference" / "records").rglob("result.json")])
RUN = ["device=cpu", "algo=td3", "beta=0", "env=nav2d_v1", "budget=smoke", "budget.total_steps=200",
       "budget.start_steps=100", "budget.eval_every=100", "budget.final_window=100", "budget.eval_episodes=1",
       "budget.checkpoint_every=100", "env.max_episode_steps=50", "algo.hidden=[8]", "algo.batch_size=8",
       "progress=false", "threads=1", "keep_checkpoint=true"]


def keys(part: type) -> list[str]:
    """The keys of a part of result.json, in the order the schema writes them."""
    return [f.name for f in fields(part) if f.name != "extra"]


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Path, Path]:
    """A real run, completed (its first record), and a copy of it killed after its last checkpoint and run again:
    a record that resumed, of two attempts."""
    root = tmp_path_factory.mktemp("record")
    lifecycle.run(compose_config(*RUN), root / "first")
    resumed = Path(shutil.copytree(root / "first", root / "resumed"))
    (resumed / "agent.pt").unlink()
    record = json.loads((resumed / "result.json").read_text())
    (resumed / "result.json").write_text(json.dumps({**record, "status": "running", "final_return": None}))
    lifecycle.run(compose_config(*RUN), resumed)
    return root / "first" / "result.json", resumed / "result.json"


def test_the_schema_is_the_keys_a_real_run_writes(written):
    first, resumed = (json.loads(path.read_text()) for path in written)
    assert list(resumed) == keys(RunRecord)
    assert list(first) == [key for key in keys(RunRecord) if key != "resumed_from"]  # it started at step 0
    assert list(resumed["resumed_from"]) == keys(ResumedFrom)
    assert [list(attempt) for attempt in resumed["attempts"]] == [keys(Attempt)] * 2
    assert [a["status"] for a in resumed["attempts"]] == ["completed", "completed"] and resumed["restarts"] == 1


def test_a_record_read_and_written_again_is_the_same_bytes(written, tmp_path):
    for k, path in enumerate(written):
        record = read_record(path)
        assert record.to_json() == json.loads(path.read_text())
        (tmp_path / str(k)).mkdir()
        RunDirectory(tmp_path / str(k)).write_result(record)
        assert (tmp_path / str(k) / "result.json").read_bytes() == path.read_bytes()


@pytest.mark.parametrize("path", STORED, ids=lambda path: str(path.parent.relative_to(ROOT)))
def test_every_stored_record_reads_back_as_it_is(path):
    """The legacy runs (written before attempts were kept), the reference records (before files_sha256): the typed
    record gives back their JSON; the migration step changes nothing but what they lack."""
    stored = json.loads(path.read_text())
    assert RunRecord.from_json(stored).to_json() == stored
    now = migrated(stored)
    assert {key: value for key, value in now.items() if key in stored} == stored
    assert set(now) - set(stored) <= {"attempts", "restarts"}


def test_a_record_of_this_codes_form_is_its_own_migration(written):
    for path in written:
        stored = json.loads(path.read_text())
        assert migrated(stored) == stored


def test_a_record_written_before_attempts_were_kept_is_read_as_one_attempt():
    path = LEGACY / "legacy" / "td3" / "nav2d_v1" / "beta0.0-n1" / "algo.batch_size=8,algo.hidden=[8]" / "seed0" / \
        "result.json"
    stored = json.loads(path.read_text())
    assert "attempts" not in stored and "restarts" not in stored
    record = read_record(path)
    assert record.restarts == 0
    assert record.attempts == [Attempt(**{key: stored[key] for key in (
        "started_at", "hostname", "slurm", "torch_threads", "finished_at", "status", "steps", "wall_time_s",
        "env_steps_per_s", "error")}, start_step=0)]
    assert record.to_json() == {**stored, "attempts": [record.attempts[0].to_json()], "restarts": 0}


def test_a_record_written_with_a_status_member_is_the_same_bytes_as_with_its_string(written, tmp_path):
    record = read_record(written[0])
    for status in Status:
        (tmp_path / "member").mkdir(exist_ok=True)
        (tmp_path / "string").mkdir(exist_ok=True)
        RunDirectory(tmp_path / "member").write_result(
            replace(record, status=status, attempts=[replace(record.attempts[0], status=status)]))
        RunDirectory(tmp_path / "string").write_result(
            replace(record, status=status.value, attempts=[replace(record.attempts[0], status=status.value)]))
        assert (tmp_path / "member" / "result.json").read_bytes() == (tmp_path / "string" / "result.json").read_bytes()
        assert f"{status}" == str(status) == status.value == status  # messages say the word, as they did


@pytest.mark.parametrize(("change", "problem"), [
    (lambda r: r.pop("steps"), "lacks steps, which every completed record holds"),
    (lambda r: r.update(status="queued"), "holds status='queued', none of completed, running, interrupted"),
    (lambda r: r["attempts"].append("lost"), "holds a part that is not as this code writes it"),
    (lambda r: r["attempts"][0].pop("start_step"), "holds a part that is not as this code writes it"),
])
def test_a_damaged_record_is_refused_naming_the_file(written, tmp_path, change, problem):
    record = json.loads(written[0].read_text())
    change(record)
    path = tmp_path / "result.json"
    path.write_text(json.dumps(record))
    with pytest.raises(RunRecordUnreadable, match="Restore it from a backup") as refused:
        read_record(path)
    assert str(refused.value).startswith(f"{path} {problem}")


def test_keys_of_a_newer_version_are_kept_when_the_record_is_written_again(written, tmp_path):
    stored = json.loads(written[1].read_text())
    stored["gpu_name"] = "H100"
    stored["attempts"][0]["preempted_by"] = "job 7"
    (tmp_path / "result.json").write_text(json.dumps(stored))
    record = read_record(tmp_path / "result.json")
    assert record.extra == {"gpu_name": "H100"} and record.to_json() == stored
    RunDirectory(tmp_path).write_result(record)
    assert json.loads((tmp_path / "result.json").read_text()) == stored
    # a resume by this code keeps them too: the run's keys, and its earlier attempts' own
    resumed = replace(record, attempts=None, restarts=None, extra={})
    attempts.begin(resumed, record, start_step=200)
    assert resumed.extra == {"gpu_name": "H100"} and resumed.attempts[0].extra == {"preempted_by": "job 7"}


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
        record["files"], record["files_sha256"] = vouched_files(copy)  # as a completed record holds them
        assert completed_run_problems(copy, as_record(record)) == []
        record["final_return"] = math.nextafter(record["final_return"], math.inf)
        (problem,) = completed_run_problems(copy, as_record(record))
        assert "the record was changed after the run wrote it" in problem
