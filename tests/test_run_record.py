"""The one list of run statuses (rdr/run_record.py): every writer and reader of result.json's status uses it, and a
record holds the same bytes as when statuses were plain strings."""

from analysis.report_page import REMEDIES
from analysis.rescoring import UNSCORED
from analysis.runs import STATUSES
from rdr import tracking
from rdr.records import RunDirectory
from rdr.run_record import Status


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
