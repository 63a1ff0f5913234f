"""Every attempt of a run, in its result.json: where each started and stopped, its wall time and env-steps/s.

A run may take several attempts: a rerun after a crash, a SLURM requeue after a preemption or a time limit.
result.json's `attempts` lists them in order, each with how it ended (status, error); `restarts` counts
those after the first; the top-level `wall_time_s` and `env_steps_per_s` cover the whole run: the summed
wall time of the attempts' training loops, and the env steps they ran (steps an attempt ran past the
checkpoint the next one resumed from included: they were computed) over that time. An attempt that ended
without recording how (SIGKILL, the OOM killer, a node failure) keeps the numbers of its last evaluation,
and the next attempt marks it `lost`.
A record written before attempts were kept reads as one attempt, from its top-level keys (the migration step,
rdr.storage.run_record.migrated).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from rdr.storage.records import RunDirectory
from rdr.storage.run_record import ATTEMPT_PROVENANCE, Attempt, RunRecord, Status

LOST = "lost"  # an attempt's status only, never a run's: it ended without recording how (SIGKILL, OOM, a node)


def threads_of(record: RunRecord, attempt: Attempt) -> int:
    """The torch threads an attempt ran with: its record's config's `threads` where that is set, else the
    `torch_threads` it recorded. Records written before the run applied `threads` ahead of recording it hold torch's
    default there (a threads=1 run on two cores says 2), so where the two differ the config is right."""
    configured = (record.config or {}).get("threads")
    if isinstance(configured, int) and configured > 0:
        return configured
    return int(attempt.torch_threads or 1)


def recorded(stored: RunRecord | None) -> list[Attempt]:
    """Copies of the attempts a stored result.json holds (an older record's: rdr.storage.run_record.migrated), the
    last one closed."""
    attempts = [replace(attempt) for attempt in stored.attempts or ()] if stored is not None else []
    if attempts and attempts[-1].status == Status.RUNNING:  # its process died without closing it
        attempts[-1].status = LOST
    return attempts


def begin(record: RunRecord, stored: RunRecord | None, start_step: int) -> None:
    """Open this attempt in `record` (the run's new result.json), after the attempts `stored` holds; the keys of
    `stored` this code does not know (a newer version's) stay in the record, as that version wrote them."""
    record.attempts = [*recorded(stored), Attempt(**{key: getattr(record, key) for key in ATTEMPT_PROVENANCE},
                                                  finished_at=None, status=Status.RUNNING, start_step=start_step,
                                                  steps=start_step, wall_time_s=0.0, env_steps_per_s=None)]
    record.restarts = len(record.attempts) - 1
    if stored is not None:
        record.extra = dict(stored.extra)


def update(record: RunRecord, step: int, wall_time_s: float) -> None:
    """This attempt reached `step` after `wall_time_s` seconds of training; the run's totals follow."""
    current = record.attempts[-1]
    current.steps, current.wall_time_s = step, wall_time_s
    current.env_steps_per_s = (step - current.start_step) / wall_time_s if wall_time_s > 0 else None
    timed = [a for a in record.attempts if a.wall_time_s]
    walls = [a.wall_time_s for a in timed]
    steps = sum(a.steps - (a.start_step or 0) for a in timed)
    record.wall_time_s = sum(walls) if walls else None
    record.env_steps_per_s = steps / sum(walls) if walls else None


def close(record: RunRecord, wall_time_s: float | None) -> None:
    """End this attempt with the record's status, step and end time (wall_time_s None: its loop never began)."""
    current = record.attempts[-1]
    update(record, record.steps if wall_time_s is not None else current.start_step, wall_time_s or 0.0)
    current.status, current.finished_at, current.error = record.status, record.finished_at, record.error


class AttemptRecorder:
    """A row sink that records the attempt's step and wall time at every evaluation, so an attempt that dies
    without closing keeps its numbers up to its last evaluation."""

    def __init__(self, directory: RunDirectory, record: RunRecord) -> None:
        self.directory, self.record = directory, record

    def __call__(self, kind: str, row: dict[str, Any]) -> None:
        if kind == "eval":
            update(self.record, int(row["step"]), float(row["wall_time_s"]))
            self.directory.write_result(self.record)
