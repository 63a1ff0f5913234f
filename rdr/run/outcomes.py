"""How a run that raised ends: ENDINGS, the one table from the exception to the status result.json records
(rdr.storage.run_record.Status), what the record's `error` says, and what follows once the record is written (what the
user is told, what the caller sees raised). The first row whose exception matches applies:

    raised                                  status       then
    Preempted (a preemption signal, Ctrl-C) interrupted  the signal handed on (rdr.run.signals); a checkpoint was
                                                         saved at its step, and rerunning the command resumes
    KeyboardInterrupt (a second Ctrl-C)     interrupted  RunInterrupted; the rerun resumes from the last checkpoint
    StopRun (a row sink: the tuner's pruner) its own     raised on (pruned: not a result), its checkpoint removed
    Diverged (a NaN or infinite loss)       diverged     raised on; a rerun skips it unless retry=diverged
    OSError, CheckpointError, or an error   failed       StorageFailed: what result.json now says, and to free
      raised from an OSError (the storage)               space and rerun
    anything else, SystemExit included      failed       raised on

A run that raises nothing completed: agent.pt holds the trained networks (rdr.run.attempt_record.complete).
"""

from __future__ import annotations

import functools
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import NoReturn

from hydra.errors import CompactHydraException

from rdr.config.schema import Config
from rdr.loop.train import CheckpointError, Diverged
from rdr.run.attempt_record import now
from rdr.run.signals import Preempted, PreemptionGuard, RunInterrupted
from rdr.storage import checkpoint
from rdr.storage.records import RunDirectory
from rdr.storage.run_record import RunRecord, Status


class StopRun(Exception):
    """Raised by a sink to end the run early (the tuner's pruner); the run is recorded with `status`
    (e.g. pruned), not as failed."""

    def __init__(self, status: Status, reason: str) -> None:
        super().__init__(reason)
        self.status = status


class StorageFailed(RuntimeError, CompactHydraException):
    """A file of the run could not be written (a full disk, a read-only directory, a quota); the message says which,
    how result.json records the run, and what to do."""


@dataclass
class Ended:
    """An attempt that raised `err` with its loop at `step`, as the rows of ENDINGS see it."""

    err: BaseException
    step: int
    directory: RunDirectory
    cfg: Config
    guard: PreemptionGuard

    @functools.cached_property
    def last_checkpoint(self) -> int:
        """The step the newest checkpoint on disk resumes from (0 without one); read, not verified."""
        for path in (self.directory.checkpoint_path, self.directory.previous_checkpoint_path):
            try:
                return checkpoint.peek_step(path)
            except (OSError, ValueError, checkpoint.Damaged):
                continue
        return 0


@dataclass(frozen=True)
class Ending:
    """One row of ENDINGS: the exceptions it takes (and those an exception may be raised from), the status it
    records (None: the exception's own, StopRun's), whether it is a failure (the record keeps the traceback, and
    loses what a completion that failed had written), the record's error, and what follows the record."""

    raised: tuple[type[BaseException], ...]
    status: Status | None
    failure: bool
    error: Callable[[Ended], str]
    then: Callable[[Ended, bool], NoReturn]  # told whether result.json could be written
    raised_from: tuple[type[BaseException], ...] = ()

    def matches(self, err: BaseException) -> bool:
        return isinstance(err, self.raised) or isinstance(err.__cause__, self.raised_from)

    def status_of(self, err: BaseException) -> Status:
        return err.status if self.status is None else self.status

    def record(self, record: RunRecord, ended: Ended) -> None:
        """Put how the run ended into its record (called while the exception is handled: its traceback)."""
        record.end(self.status_of(ended.err), ended.step, now(), self.error(ended))
        if self.failure:  # a completion that failed included, which then vouches for no file
            record.traceback, record.final_return = traceback.format_exc(), None
            record.files = record.files_sha256 = None


def _said(ended: Ended) -> str:
    return str(ended.err)


def _named(ended: Ended) -> str:
    return f"{type(ended.err).__name__}: {ended.err}"


def _stopped_at_once(ended: Ended) -> str:
    return f"stopped at once by Ctrl-C at step {ended.step}; the last checkpoint is step {ended.last_checkpoint}"


def _hand_the_signal_on(ended: Ended, recorded: bool) -> NoReturn:
    print(f"{ended.err}: rerun the same command to resume {ended.directory.path}")
    ended.guard.pass_on(ended.err.signum)


def _resume_from_the_last_checkpoint(ended: Ended, recorded: bool) -> NoReturn:
    print(f"stopped at once at step {ended.step} by a second Ctrl-C: rerun the same command to resume "
          f"{ended.directory.path} from its last checkpoint (step {ended.last_checkpoint})")
    raise RunInterrupted from None


def _drop_the_checkpoint(ended: Ended, recorded: bool) -> NoReturn:
    if not ended.cfg.keep_checkpoint:
        ended.directory.remove_checkpoint()  # a stopped run is not resumed; its replay buffer can be GBs
    raise ended.err


def _storage_failed(ended: Ended, recorded: bool) -> NoReturn:
    raise StorageFailed(storage_message(ended.directory, ended.err, recorded)) from ended.err


def _raise_on(ended: Ended, recorded: bool) -> NoReturn:
    raise ended.err


ENDINGS: tuple[Ending, ...] = (
    Ending((Preempted,), Status.INTERRUPTED, False, _said, _hand_the_signal_on),
    Ending((KeyboardInterrupt,), Status.INTERRUPTED, False, _stopped_at_once, _resume_from_the_last_checkpoint),
    Ending((StopRun,), None, False, _said, _drop_the_checkpoint),
    Ending((Diverged,), Status.DIVERGED, True, _named, _raise_on),
    # the storage, not the code, ended the run: a checkpoint that could not be written, a tracker that could not
    # open its files
    Ending((OSError, CheckpointError), Status.FAILED, True, _named, _storage_failed, raised_from=(OSError,)),
    Ending((BaseException,), Status.FAILED, True, _named, _raise_on),
)


def ending_of(err: BaseException) -> Ending:
    return next(row for row in ENDINGS if row.matches(err))


def status_of(err: BaseException | None) -> Status:
    """The status result.json records for a run that raised `err` (None: it completed); the trackers close their
    runs with it too (rdr.recording.tracking.Trackers)."""
    return Status.COMPLETED if err is None else ending_of(err).status_of(err)


def storage_message(directory: RunDirectory, err: BaseException, recorded: bool | None) -> str:
    """`recorded`: whether result.json now says failed; None: the write failed before this attempt touched it."""
    if recorded is None:
        where = f"{directory.result_path} was not changed by this launch"
    elif recorded:
        where = f"{directory.result_path} records the run as failed"
    else:
        where = (f"{directory.result_path} could not be updated either, so it still says running (`python -m "
                 "analysis status` shows the run as interrupted once its files are stale)")
    return (f"{err}\n{where}; nothing of the failed write was left behind. Free space (or make {directory.path} "
            "writable) and rerun the same command: it resumes from the last good checkpoint.")
