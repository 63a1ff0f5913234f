"""What a launch does with a run directory that holds the run already: skip it (completed; diverged, unless a
retry is asked for), or restore it from a verified checkpoint and put its logs back to that checkpoint's step;
without a checkpoint, clear what an earlier attempt left. What refuses a launch (another experiment's files, a
checkpoint that fails verification, a busy directory) is rdr.storage.records' and rdr.storage.checkpoint's."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable

from rdr.config.schema import Config
from rdr.loop.train import Trainer
from rdr.recording import tracking
from rdr.storage import checkpoint, digests
from rdr.storage.records import RunDirectory
from rdr.storage.run_record import RunRecord, Status


def skip_reason(stored: RunRecord | None, retry: str | None) -> str | None:
    """Why a rerun leaves the run alone: it completed (never trained again), or it diverged and no retry
    was asked for."""
    if stored is None:
        return None
    if stored.status == Status.COMPLETED:
        final = stored.final_return
        return f"already completed (final return {final:.3f})" if final is not None else "already completed"
    if stored.status == Status.DIVERGED and retry is None:
        return (f"diverged ({stored.error}); rerun with retry=diverged to resume it from its last good "
                "checkpoint, or retry=restart to start it again from step 0")
    return None


def skip(directory: RunDirectory, cfg: Config, stored: RunRecord, reason: str) -> float:
    """Leave the run as it is, saying why (and what of a completed run's files is damaged): its final return, NaN
    for a diverged run."""
    directory.discard_hydra_files()
    completed = stored.status == Status.COMPLETED
    damaged = digests.completed_run_problems(directory.path, stored) if completed else []
    print(f"skipped: {directory.path} {reason}" + tracking.skip_notice(cfg, directory.path, stored.status))
    for line in damaged:
        print(f"warning: {line}", file=sys.stderr)
    return stored.final_return if completed else math.nan


def restore(build: Callable[[], Trainer], found: checkpoint.Verified) -> Trainer:
    """A trainer restored from a verified checkpoint; RestoreFailed if this code cannot take its state."""
    trainer = build()
    try:
        trainer.restore(found.state, found.header["replay"])
    except Exception as err:  # a chunk that does not decode, a state dict of other shapes, a missing entry
        raise checkpoint.RestoreFailed(str(err)) from err
    return trainer


def rewind(directory: RunDirectory, found: checkpoint.Verified | None, record: RunRecord) -> None:
    """Put the logs to the restored checkpoint's step (from its copy of them; a checkpoint written before
    checkpoints carried one: trimmed); without a checkpoint, clear what an earlier attempt left (retry=restart,
    or the files of a save that never committed)."""
    if found is None:
        print(f"run directory: {directory.path}")
        directory.remove_checkpoint()
        for csv_log in directory.logs:
            csv_log.remove()
        return
    checkpoint.set_aside_rejected(directory, found)
    logs = checkpoint.logs_of(found.state)
    for csv_log in directory.logs:
        if logs is None:
            csv_log.trim_after(found.step)
        else:
            csv_log.restore(logs.get(csv_log.name, b""))
    for line in found.rejected + record.resumed_from.repaired:
        print(f"warning: {line}", file=sys.stderr)
    fallback = f" (the previous good checkpoint, {found.path.name}; logs trimmed to it)"
    print(f"resuming {directory.path} from step {found.step}"
          + (fallback if found.path != directory.checkpoint_path else ""))
