"""rdr.run.outcomes.ENDINGS, row by row: the status each exception records, the record's error, whether it keeps the
traceback, and what follows the record (what the caller sees raised)."""

from __future__ import annotations

import errno
import signal
from pathlib import Path
from types import SimpleNamespace

import pytest

from rdr.loop.train import CheckpointError, Diverged
from rdr.run.outcomes import ENDINGS, Ended, StopRun, StorageFailed, ending_of
from rdr.run.signals import Preempted, PreemptionGuard, RunInterrupted
from rdr.storage.records import FILES_DIGEST_KEY, FILES_KEY, RunDirectory
from rdr.storage.run_record import RunRecord, Status, migrated

STEP = 40


def raised_from_oserror() -> RuntimeError:
    try:
        raise OSError(errno.EDQUOT, "Disk quota exceeded")
    except OSError as err:
        try:
            raise RuntimeError("logger=tensorboard: could not start") from err
        except RuntimeError as wrapped:
            return wrapped


# (what was raised, the status recorded, the record's error, a failure?, what the caller then sees raised)
ROWS = [
    (Preempted(signal.SIGTERM, STEP), Status.INTERRUPTED, f"SIGTERM at step {STEP}; checkpoint saved", False,
     SystemExit),  # handed on to the default handler: the process ends as the signal would have ended it
    (KeyboardInterrupt(), Status.INTERRUPTED, f"stopped at once by Ctrl-C at step {STEP}; the last checkpoint is "
     "step 0", False, RunInterrupted),
    (StopRun(Status.PRUNED, "pruned at step 40"), Status.PRUNED, "pruned at step 40", False, StopRun),
    (Diverged("critic_loss became nan at step 40"), Status.DIVERGED, "Diverged: critic_loss became nan at step 40",
     True, Diverged),
    (OSError(errno.ENOSPC, "No space left on device"), Status.FAILED,
     "OSError: [Errno 28] No space left on device", True, StorageFailed),
    (CheckpointError("could not write the checkpoint"), Status.FAILED,
     "CheckpointError: could not write the checkpoint", True, StorageFailed),
    (raised_from_oserror(), Status.FAILED, "RuntimeError: logger=tensorboard: could not start", True, StorageFailed),
    (ValueError("a bug"), Status.FAILED, "ValueError: a bug", True, ValueError),
    (SystemExit(3), Status.FAILED, "SystemExit: 3", True, SystemExit),
]


def end(exc: BaseException, path: Path, keep_checkpoint: bool = False) -> tuple[RunRecord, BaseException]:
    """The record of a run that raised `exc` at STEP after completing (digests written), and what followed it."""
    record = RunRecord.from_json(migrated({"status": "completed", "final_return": 1.5, "steps": STEP, "identity": {},
                                           FILES_KEY: {}, FILES_DIGEST_KEY: "0" * 64}))
    try:
        raise exc
    except BaseException as err:
        ended = Ended(err, STEP, RunDirectory(path), SimpleNamespace(keep_checkpoint=keep_checkpoint),
                      PreemptionGuard())
        ending = ending_of(err)
        ending.record(record, ended)
        with pytest.raises(BaseException) as then:
            ending.then(ended, True)
    return record, then.value


@pytest.mark.parametrize(("exc", "status", "error", "failure", "then"), ROWS, ids=[type(r[0]).__name__ for r in ROWS])
def test_each_row_records_its_status_and_error_then_raises_what_the_caller_sees(exc, status, error, failure, then,
                                                                               tmp_path):
    record, raised = end(exc, tmp_path)
    assert (record.status, record.error, record.steps) == (status, error, STEP)
    assert record.finished_at is not None
    assert (record.traceback is not None) == failure
    assert (record.final_return is None) == failure  # a completion that failed is no result
    written = record.to_json()
    assert (FILES_KEY not in written and FILES_DIGEST_KEY not in written) == failure
    assert type(raised) is then
    if then is SystemExit and isinstance(exc, Preempted):
        assert raised.code == 128 + signal.SIGTERM
    if then is StorageFailed:
        assert str(exc) in str(raised) and "records the run as failed" in str(raised)
        assert "Free space" in str(raised) and raised.__cause__ is exc


def test_every_row_is_checked_and_the_first_match_wins():
    assert sorted({ENDINGS.index(ending_of(row[0])) for row in ROWS}) == list(range(len(ENDINGS)))
    assert ending_of(RunInterrupted()) is ending_of(KeyboardInterrupt())  # a handled Ctrl-C is a Ctrl-C


@pytest.mark.parametrize("keep", [False, True])
def test_a_stopped_run_keeps_its_checkpoint_only_if_asked(tmp_path, keep):
    directory = RunDirectory(tmp_path)
    directory.checkpoint_path.write_bytes(b"checkpoint")
    end(StopRun(Status.PRUNED, "pruned"), tmp_path, keep_checkpoint=keep)
    assert directory.checkpoint_path.exists() == keep
