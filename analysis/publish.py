"""``python -m analysis publish SWEEP --to DIR``: copy a sweep's finished run records into a folder to commit.

    python -m analysis publish runs/reference --to results/reference/records/reference

Copies the sweep's multirun.yaml (its plan) and, of every completed run whose files pass their digests, what
the results page and its checks read: result.json, eval.csv, train.csv, trajectories/ and .hydra/. Weights
(agent.pt) and checkpoints stay behind: result.json still vouches for agent.pt, so the checks of published
records name the files they skip (rdr.storage.digests.completed_run_problems with ``only``). A file already published
is never overwritten: if it differs, the copy stops and names it.
"""

from __future__ import annotations

import filecmp
import shutil
import sys
from pathlib import Path

from analysis.sweep_plan import PLAN_FILE
from rdr.storage.digests import completed_run_problems
from rdr.storage.records import RESULT, RunRecordUnreadable, read_record, run_dirs_under
from rdr.storage.run_record import RunRecord, Status

PUBLISHED = ("result.json", "eval.csv", "train.csv")
PUBLISHED_DIRS = ("trajectories", ".hydra")


class PublishError(Exception):
    """A published file that differs from the run's own."""


def published_files(run_dir: Path) -> list[Path]:
    """The files of a run that are published, relative to the run directory."""
    names = [Path(n) for n in PUBLISHED if (run_dir / n).is_file()]
    for folder in PUBLISHED_DIRS:
        names += sorted(p.relative_to(run_dir) for p in (run_dir / folder).glob("*") if p.is_file())
    return names


def vouched_published(record: RunRecord) -> list[str]:
    """The vouched files (result.json's ``files``) that are published: all but the weights."""
    return [name for name in record.files or {} if name.split("/")[0] in (*PUBLISHED, *PUBLISHED_DIRS)]


def _copy(source: Path, target: Path) -> bool:
    if target.exists():
        if not filecmp.cmp(source, target, shallow=False):
            raise PublishError(f"{target} is already published and differs from {source}; nothing was overwritten")
        return False
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(source, target)
    return True


def publish(sweep: Path, dest: Path) -> int:
    """Publish ``sweep``'s completed runs under ``dest``; returns the number of files copied."""
    copied = 0
    if (sweep / PLAN_FILE).is_file():
        target = dest / PLAN_FILE
        if target.exists() and not filecmp.cmp(sweep / PLAN_FILE, target, shallow=False):
            shutil.copy2(sweep / PLAN_FILE, target)  # the plan of the newest launch; it names no result
        else:
            _copy(sweep / PLAN_FILE, target)
    for run_dir in run_dirs_under([sweep]):
        try:
            record = read_record(run_dir / RESULT)
        except RunRecordUnreadable as err:
            print(f"not published, unreadable: {err}", file=sys.stderr)  # noqa: T201
            continue
        if record.status != Status.COMPLETED:
            continue
        problems = completed_run_problems(run_dir, record, only=vouched_published(record))
        if problems:
            print(f"not published, damaged: {run_dir}: {problems[0]}", file=sys.stderr)  # noqa: T201
            continue
        relative = run_dir.relative_to(sweep)
        copied += sum(_copy(run_dir / name, dest / relative / name) for name in published_files(run_dir))
    return copied
