"""Every attempt of a run, in its result.json: where each started and stopped, its wall time and env-steps/s.

A run may take several attempts: a rerun after a crash, a SLURM requeue after a preemption or a time limit.
result.json's `attempts` lists them in order, each with how it ended (status, error); `restarts` counts
those after the first; the top-level `wall_time_s` and `env_steps_per_s` cover the whole run: the summed
wall time of the attempts' training loops, and the env steps they ran (steps an attempt ran past the
checkpoint the next one resumed from included: they were computed) over that time. An attempt that ended
without recording how (SIGKILL, the OOM killer, a node failure) keeps the numbers of its last evaluation,
and the next attempt marks it `lost`.
A record written before attempts were kept reads as one attempt, from its top-level keys.
"""

from __future__ import annotations

from typing import Any

from rdr.storage.records import RunDirectory
from rdr.storage.run_record import Status

ATTEMPT_KEYS = ("started_at", "hostname", "slurm", "torch_threads")  # copied from the attempt's own provenance
LOST = "lost"  # an attempt's status only, never a run's: it ended without recording how (SIGKILL, OOM, a node)


def recorded(stored: dict | None) -> list[dict]:
    """The attempts a stored result.json holds, the last one closed."""
    if stored is None:
        return []
    if isinstance(stored.get("attempts"), list):
        attempts = [dict(a) for a in stored["attempts"]]
    else:  # written before attempts were kept: the top-level keys are its last attempt's
        start = (stored.get("resumed_from") or {}).get("step", 0)
        attempts = [{**{k: stored.get(k) for k in ATTEMPT_KEYS}, "finished_at": stored.get("finished_at"),
                     "status": stored.get("status"), "error": stored.get("error"), "start_step": start,
                     "steps": stored.get("steps") or 0, "wall_time_s": stored.get("wall_time_s"),
                     "env_steps_per_s": stored.get("env_steps_per_s")}]
    if attempts and attempts[-1].get("status") == Status.RUNNING:  # its process died without closing it
        attempts[-1]["status"] = LOST
    return attempts


def begin(record: dict, stored: dict | None, start_step: int) -> None:
    """Open this attempt in `record` (the run's new result.json), after the attempts `stored` holds."""
    record["attempts"] = [*recorded(stored), {**{k: record.get(k) for k in ATTEMPT_KEYS}, "finished_at": None,
                                              "status": Status.RUNNING, "start_step": start_step, "steps": start_step,
                                              "wall_time_s": 0.0, "env_steps_per_s": None}]
    record["restarts"] = len(record["attempts"]) - 1


def update(record: dict, step: int, wall_time_s: float) -> None:
    """This attempt reached `step` after `wall_time_s` seconds of training; the run's totals follow."""
    current = record["attempts"][-1]
    ran = step - current["start_step"]
    current.update(steps=step, wall_time_s=wall_time_s, env_steps_per_s=ran / wall_time_s if wall_time_s > 0 else None)
    walls = [a["wall_time_s"] for a in record["attempts"] if a.get("wall_time_s")]
    steps = sum(a["steps"] - (a.get("start_step") or 0) for a in record["attempts"] if a.get("wall_time_s"))
    record["wall_time_s"] = sum(walls) if walls else None
    record["env_steps_per_s"] = steps / sum(walls) if walls else None


def close(record: dict, wall_time_s: float | None) -> None:
    """End this attempt with the record's status, step and end time (wall_time_s None: its loop never began)."""
    update(record, record["steps"] if wall_time_s is not None else record["attempts"][-1]["start_step"],
           wall_time_s or 0.0)
    record["attempts"][-1].update(status=record["status"], finished_at=record["finished_at"], error=record.get("error"))


class AttemptRecorder:
    """A row sink that records the attempt's step and wall time at every evaluation, so an attempt that dies
    without closing keeps its numbers up to its last evaluation."""

    def __init__(self, directory: RunDirectory, record: dict) -> None:
        self.directory, self.record = directory, record

    def __call__(self, kind: str, row: dict[str, Any]) -> None:
        if kind == "eval":
            update(self.record, int(row["step"]), float(row["wall_time_s"]))
            self.directory.write_result(self.record)
