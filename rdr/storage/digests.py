"""What a checkpoint and a completed run's result.json vouch for: the size, SHA-256 and (for eval.csv and train.csv)
row count of every file a later command reads, and the checks of the files on disk against them.

A checkpoint carries a copy of eval.csv and train.csv as they stood at its step (so a resume restores a log that lost
rows); a completed run's result.json holds `files`, the digests of eval.csv, train.csv, agent.pt and the trajectory
files, written in one place (`vouched_files`). The analysis, the skip of a completed run and rdr.setup.loading check
them. Digests cover whole files, whatever columns eval.csv has. Records written before `files` existed are checked as
far as their budget allows: eval.csv must hold whole rows at every evaluation step.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np

from rdr.storage.records import AGENT, EVAL, FILES_KEY, RESULT, TRAIN, files_digest, whole_rows
from rdr.storage.run_record import RunRecord, final_return

TRAJECTORIES = "trajectories"
RESTORE_REMEDY = ("Restore {file} from a backup, or move {run} away and rerun the run's command to train it again "
                  "(on the CPU it gives the same result).")


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()  # read in 1 MiB blocks (hashlib.file_digest is Python 3.11's)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def log_digest(text: bytes) -> dict[str, Any]:
    """rows (data lines, the header not counted), bytes and SHA-256 of a CSV log's text."""
    return {"rows": max(text.count(b"\n") - 1, 0), "bytes": len(text), "sha256": hashlib.sha256(text).hexdigest()}


def file_digest(path: Path) -> dict[str, Any]:
    if path.suffix == ".csv":
        return log_digest(path.read_bytes())
    return {"bytes": path.stat().st_size, "sha256": file_sha256(path)}


def vouched_files(run_dir: Path) -> tuple[dict[str, Any], str]:
    """What a completed run's record holds of its files: their digests by path relative to the run directory
    (RunRecord.files), and the digest of those (RunRecord.files_sha256)."""
    paths = [run_dir / EVAL, run_dir / TRAIN, run_dir / AGENT, *sorted((run_dir / TRAJECTORIES).glob("*.npz"))]
    files = {path.relative_to(run_dir).as_posix(): file_digest(path) for path in paths if path.is_file()}
    return files, files_digest(files)


def _describe(digest: dict[str, Any]) -> str:
    rows = f"{digest['rows']} rows, " if "rows" in digest else ""
    return f"{rows}{digest['bytes']} bytes, sha256 {digest['sha256'][:12]}..."


def file_problem(run_dir: Path, name: str, vouched: dict[str, Any]) -> str | None:
    """What is wrong with the file `name` of the run against the digest its record vouches for (None: nothing)."""
    path = run_dir / name
    if not path.is_file():
        return f"{path} is missing (the run's record vouches for {_describe(vouched)})"
    found = file_digest(path)
    if found["sha256"] == vouched["sha256"]:
        return None
    return (f"{path} holds {_describe(found)}; the run's record vouches for {_describe(vouched)}: it was cut short "
            "or changed after the run wrote it")


def completed_run_problems(run_dir: Path, record: RunRecord, only: Collection[str] | None = None) -> list[str]:
    """Every file of a completed run (or of `only` those) that is not what its result.json vouches for, one line
    each with the remedy, and a final_return other than its eval.csv's; for a record without digests (written
    before they existed), eval.csv's rows against the run's budget."""
    vouched = record.files
    if vouched is None:
        found = {EVAL: _legacy_eval_problem(run_dir, record)}
    else:
        found = {name: file_problem(run_dir, name, digest) for name, digest in vouched.items()
                 if only is None or name in only}
        if not found.get(EVAL) and EVAL in vouched:
            found[RESULT] = _final_return_problem(run_dir, record)
    return [f"{problem}. {RESTORE_REMEDY.format(file=name, run=run_dir)}" for name, problem in found.items() if problem]


def _final_return_problem(run_dir: Path, record: RunRecord) -> str | None:
    """A completed record's final_return against the one its vouched eval.csv gives: the same float, as the loop
    computed both from the same rows (the CSV keeps every float's digits)."""
    budget = (record.config or {}).get("budget", {})
    if not {"total_steps", "final_window"} <= set(budget):
        return None
    header, rows, _ = whole_rows((run_dir / EVAL).read_bytes().decode(errors="replace"))
    if header is None or "return_mean" not in header:
        return None
    column = header.index("return_mean")
    recomputed = final_return(((float(row[0]), row[column]) for row in rows), budget["total_steps"],
                              budget["final_window"])
    if record.final_return == recomputed or (record.final_return is None and math.isnan(recomputed)):
        return None
    return (f"{run_dir / RESULT} holds final_return={record.final_return!r}, but its eval.csv gives {recomputed!r}: "
            "the record was changed after the run wrote it")


def _legacy_eval_problem(run_dir: Path, record: RunRecord) -> str | None:
    """eval.csv of a completed run recorded without digests: whole rows at exactly the budget's evaluation steps."""
    path = run_dir / EVAL
    if not path.is_file():
        return f"{path} is missing"
    budget = (record.config or {}).get("budget", {})
    header, rows, torn = whole_rows(path.read_bytes().decode(errors="replace"))
    steps = [float(row[0]) for row in rows]
    if "eval_every" in budget and "total_steps" in budget:
        every, total = int(budget["eval_every"]), int(budget["total_steps"])
        expected = [float(step) for step in range(every, total + 1, every)]
        if steps != expected:
            return (f"{path} holds {len(steps)} whole rows (steps {_steps(steps)}); a completed run of "
                    f"budget.total_steps={total}, budget.eval_every={every} holds {len(expected)} (steps "
                    f"{_steps(expected)})" + (f", and {torn} torn rows" if torn else ""))
    if torn or header is None:
        return f"{path} holds {torn} torn rows (cut short, or with a wrong field count or step order)"
    return None


def _steps(steps: list[float]) -> str:
    shown = [f"{s:g}" for s in steps]
    return ", ".join(shown if len(shown) <= 6 else [*shown[:3], "...", *shown[-2:]]) or "none"


def log_repairs(run_dir: Path, logs: dict[str, bytes], step: int, checkpoint_name: str) -> list[str]:
    """Before a resume restores eval.csv and train.csv from a checkpoint's copy: for each log whose rows up to the
    checkpoint are not that copy (rows lost, cut or changed; rows after the checkpoint are dropped either way), a
    line saying what the file held."""
    lines = []
    for name, text in logs.items():
        path = run_dir / name
        on_disk = path.read_bytes() if path.is_file() else None
        if on_disk.startswith(text) if on_disk is not None else not text:
            continue  # it holds what the checkpoint saw; or the log had not been started then, and still is not
        vouched = log_digest(text)["rows"]
        if on_disk is None:
            held = "was missing"
        else:
            _, rows, _ = whole_rows(on_disk.decode(errors="replace"))
            kept = sum(float(row[0]) <= step for row in rows)
            held = (f"held {kept} whole rows up to step {step}" + (", which differ from the checkpoint's" if
                                                                   kept == vouched else ""))
        lines.append(f"{path} {held}; {checkpoint_name} vouches for {vouched}: restored from {checkpoint_name}")
    return lines


def log_prefix_problems(run_dir: Path, vouched: dict[str, dict[str, Any]], step: int) -> list[str]:
    """For a checkpoint's log digests: each log whose first rows are not the ones the checkpoint vouches for."""
    lines = []
    for name, digest in vouched.items():
        if not digest["bytes"]:  # the log had not been started at the checkpoint
            continue
        path = run_dir / name
        text = path.read_bytes() if path.is_file() else b""
        cut = -1
        for _ in range(digest["rows"] + 1):  # the header and the vouched rows
            cut = text.find(b"\n", cut + 1)
            if cut < 0:
                break
        if cut < 0 or hashlib.sha256(text[: cut + 1]).hexdigest() != digest["sha256"]:
            lines.append(f"{path} lost or changed rows up to step {step}: the checkpoint vouches for {digest['rows']}")
    return lines


class NotAsWritten(ValueError):
    """A file a later command loads (agent.pt, a trajectory file) is not what the run's result.json vouches for."""


def check_vouched(path: Path) -> str | None:
    """Before loading `path` (agent.pt or a trajectory file of a run directory): raise NotAsWritten if the run's
    completed record vouches for other contents; return a warning where it vouches for nothing (a record written
    before records held digests, or a run not completed yet), None where the file is as written."""
    run_dir, name = _run_of(path)
    try:
        record = json.loads((run_dir / RESULT).read_text())
    except (OSError, ValueError):
        record = {}
    vouched = record.get(FILES_KEY) if isinstance(record, dict) else None
    if not isinstance(vouched, dict) or record.get("status") != "completed":
        return (f"{path} is loaded unverified: {run_dir / RESULT} holds no digest of it (a run not completed, or "
                "completed before records held digests)")
    if name not in vouched:
        raise NotAsWritten(f"{path} is not among the files {run_dir / RESULT} vouches for: it was added after the "
                           f"run completed. {RESTORE_REMEDY.format(file=name, run=run_dir)}")
    problem = file_problem(run_dir, name, vouched[name])
    if problem:
        raise NotAsWritten(f"{problem}. {RESTORE_REMEDY.format(file=name, run=run_dir)}")
    return None


def _run_of(path: Path) -> tuple[Path, str]:
    """The run directory holding `path` (agent.pt in it, a trajectory file in its trajectories/) and its name there."""
    if path.parent.name == TRAJECTORIES:
        return path.parent.parent, f"{TRAJECTORIES}/{path.name}"
    return path.parent, path.name


def read_npz(path: Path) -> dict[str, Any]:
    """The arrays of a trajectory file (no pickled objects), checked against the run's record where it vouches for
    the file; a file that does not decode is an error naming it, never numpy's traceback."""
    check_vouched(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {key: npz[key] for key in npz.files}
    except FileNotFoundError:
        raise
    except Exception as err:  # a cut zip (BadZipFile, EOFError), a pickled object (ValueError), ...
        raise NotAsWritten(f"{path} cannot be read as a trajectory file ({type(err).__name__}: "
                           f"{str(err).splitlines()[0] if str(err) else 'no detail'}): it was cut short or changed "
                           "after the run wrote it; rerun the run to write it again") from None
