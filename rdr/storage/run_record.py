"""What a run's result.json says of the run, and the rules that read it, each written once for training and the
analysis alike (this module imports neither the algorithms nor torch):

Status        the one list of the statuses a record holds. Training writes it, the dry run and the sweeper read it
              to skip or resume, the trackers close their runs with it, the analysis counts it. A str enum, so a
              record holds the same bytes as when it held plain strings, and a status read back equals its member.
RunRecord     result.json itself, typed: its keys are the fields, in the order they are written (Attempt, each entry
              of `attempts`; ResumedFrom, `resumed_from`). The lifecycle builds and changes one, RunDirectory writes
              it (`to_json`), and every reader gets one from rdr.storage.records.read_record (`from_json`).
migrated      the one migration step: a record of an older version (or one made by hand) in today's form.
final_return  the final-window rule: a run's result is the mean evaluation return of its last `final_window` steps.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import MISSING, dataclass, field, fields
from enum import Enum
from typing import Any, TypeVar

import numpy as np


class Status(str, Enum):
    """How a run stands, in the order the analysis shows them."""

    COMPLETED = "completed"  # reached the budget: agent.pt holds the trained networks, final_return the result
    RUNNING = "running"  # training now, or its process died before it could record how it ended
    # A preemption signal or Ctrl-C stopped it (a checkpoint saved where it arrived; a second Ctrl-C: at the last
    # one); a rerun resumes. The analysis also reads a "running" record whose files went stale as interrupted.
    INTERRUPTED = "interrupted"
    FAILED = "failed"  # any other error; a rerun resumes from the last checkpoint
    DIVERGED = "diverged"  # a loss or a parameter became NaN or infinite; skipped unless retry= is given
    PRUNED = "pruned"  # stopped early by the tuner's pruner (rdr.tune): not a result

    __str__ = str.__str__  # "completed" in messages and f-strings on every Python, not "Status.COMPLETED"


ENDED = (Status.COMPLETED, Status.PRUNED)  # a run that will not train again: every row it logged is final

Part = TypeVar("Part", bound="_Part")


@dataclass(kw_only=True)
class _Part:
    """A JSON object of result.json: its keys are the fields, written in their order. A field with a default is a key
    a record may lack (one written once it is set): it is left out while it holds its default, so a record read
    and written again is the same JSON. Keys this code does not know (a newer version's) are kept in `extra` and
    written after the known ones: rewriting a record never drops them."""

    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls: type[Part], stored: dict[str, Any]) -> Part:
        names = {f.name for f in fields(cls)} - {"extra"}
        known = {key: value for key, value in stored.items() if key in names}
        return cls(**cls._typed(known), extra={key: value for key, value in stored.items() if key not in names})

    @classmethod
    def _typed(cls, known: dict[str, Any]) -> dict[str, Any]:
        """The values of the parts that have a type of their own, from their JSON."""
        return known

    def to_json(self) -> dict[str, Any]:
        written = {f.name: _plain(getattr(self, f.name)) for f in fields(self)
                   if f.name != "extra" and (f.default is MISSING or getattr(self, f.name) is not f.default)}
        return {**written, **self.extra}


def _plain(value: Any) -> Any:
    if isinstance(value, _Part):
        return value.to_json()
    if isinstance(value, list):
        return [_plain(item) for item in value]
    return value


class _Open(Enum):
    OPEN = "open"


OPEN = _Open.OPEN
"""An attempt's `error` until the attempt is closed: the key is absent until then (null is a closed attempt's)."""

ATTEMPT_PROVENANCE = ("started_at", "hostname", "slurm", "torch_threads")  # an attempt's, copied from its record


@dataclass(kw_only=True)
class Attempt(_Part):
    """One entry of `attempts` (rdr/storage/attempts.py): one process's go at the run."""

    started_at: str | None
    hostname: str | None
    slurm: dict[str, str] | None
    torch_threads: int | None
    finished_at: str | None
    status: str  # a Status, or attempts.LOST: it ended without recording how
    start_step: int
    steps: int
    wall_time_s: float | None
    env_steps_per_s: float | None
    error: str | None | _Open = OPEN


@dataclass(kw_only=True)
class ResumedFrom(_Part):
    """`resumed_from`: the checkpoint this attempt resumed from, the files rejected on the way, the logs repaired."""

    file: str
    step: int
    rejected: list[str]
    repaired: list[str]


@dataclass(kw_only=True)
class RunRecord(_Part):
    """result.json. Fields without a default are keys every record of this code holds (null where an older one
    lacked them: `migrated`); those with a default are written once set, and are never null."""

    status: Status
    algo: str
    env: str
    beta: float
    n_actors: int
    seed: int
    sweep: str | None
    budget: str | None
    final_return: float | None
    steps: int
    total_steps: int
    wall_time_s: float | None  # the attempts' summed training time (rdr/storage/attempts.py)
    env_steps_per_s: float | None
    error: str | None
    traceback: str | None
    device: str | None
    torch_threads: int | None
    # the provenance of the attempt that wrote the record (rdr.storage.records.provenance)
    versions: dict[str, str] | None
    git_commit: str | None
    git_dirty: bool | None
    git_diff_sha256: str | None
    git_untracked: int | None
    python: str | None
    platform: str | None
    hostname: str | None
    slurm: dict[str, str] | None
    started_at: str | None
    finished_at: str | None
    identity: dict[str, Any]
    config: dict[str, Any] | None
    resumed_from: ResumedFrom | None = None  # this attempt resumed from a checkpoint
    attempts: list[Attempt] | None = None  # set when the attempt begins; an older record's: `migrated`
    restarts: int | None = None
    files: dict[str, dict[str, Any]] | None = None  # a completed run's: rdr.storage.digests.vouched_files
    files_sha256: str | None = None

    def end(self, status: Status, steps: int, finished_at: str, error: str | None = None) -> None:
        """Record how the attempt that writes the record ended (attempts.close then closes its entry alike)."""
        self.status, self.steps, self.finished_at, self.error = status, steps, finished_at, error

    @classmethod
    def _typed(cls, known: dict[str, Any]) -> dict[str, Any]:
        typed = {**known, "status": Status(known["status"])}
        if known.get("resumed_from") is not None:
            typed["resumed_from"] = ResumedFrom.from_json(known["resumed_from"])
        if known.get("attempts") is not None:
            typed["attempts"] = [Attempt.from_json(attempt) for attempt in known["attempts"]]
        return typed


def migrated(stored: dict[str, Any]) -> dict[str, Any]:
    """The one migration step: a parsed result.json of any version of this code in the form it writes now, for
    RunRecord.from_json. A key every record holds today but this one lacks (a hand-made record: the tests'
    synthetic runs) is null; a record written before attempts were kept (tests/data/legacy_runs) reads as one
    attempt, from its top-level keys, and no restarts; a resume recorded before its repairs were, none. A record of
    today's form comes back equal."""
    record = {**{f.name: None for f in fields(RunRecord) if f.default is MISSING and f.name != "extra"}, **stored}
    if not isinstance(record.get("attempts"), list):
        start = (record.get("resumed_from") or {}).get("step", 0)
        record["attempts"] = [{**{key: record[key] for key in ATTEMPT_PROVENANCE}, "finished_at": record["finished_at"],
                               "status": record["status"], "error": record["error"], "start_step": start,
                               "steps": record["steps"] or 0, "wall_time_s": record["wall_time_s"],
                               "env_steps_per_s": record["env_steps_per_s"]}]
        record.setdefault("restarts", 0)
    if isinstance(record.get("resumed_from"), dict):
        record["resumed_from"] = {"repaired": [], **record["resumed_from"]}
    return record


def as_record(record: RunRecord | dict[str, Any]) -> RunRecord:
    """`record` typed: a parsed result.json (a script's, a test's) is read through the migration."""
    return record if isinstance(record, RunRecord) else RunRecord.from_json(migrated(record))


def in_final_window(step: float, total_steps: int, final_window: int) -> bool:
    """Whether an evaluation at env step `step` is one the final return averages: one of the budget's last
    `final_window` steps (the paper: the last 100k of 1M)."""
    return step > total_steps - final_window


def final_return(evaluations: Iterable[tuple[float, float | str]], total_steps: int, final_window: int) -> float:
    """The mean of the returns of the evaluations (step, return_mean) in the final window; NaN if none is there.
    The loop, the check of a completed record against its eval.csv and the analysis all compute it here, so they
    agree to the bit: one numpy mean of the same floats in the same order (a NaN return makes it NaN)."""
    window = [float(ret) for step, ret in evaluations if in_final_window(step, total_steps, final_window)]
    return float(np.mean(window)) if window else math.nan
