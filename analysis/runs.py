"""Load run directories (any directory holding result.json) into Run records.

Analysis reads only the files training writes: result.json and eval.csv (train.csv and .hydra/ are not
needed by any table or figure). Runs are keyed on their stored identity (analysis/cells.py), never on
directory names.
"""

from __future__ import annotations

import io
import math
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from analysis.cells import cell_of, check_uniform, flat_identity
from analysis.grids import CellKey, describe_cell
from rdr.storage.digests import completed_run_problems
from rdr.storage.records import RESULT, csv_text, read_record, run_dirs_under, whole_rows
from rdr.storage.run_record import Status, final_return

STATUSES = tuple(s.value for s in Status)  # the status table's columns, in the enum's order
"""A run is interrupted if result.json says so (a signal or Ctrl-C stopped it), and also if it still says running
but its files have not changed for ``stale_after_s`` seconds: it crashed, was killed, or waits to be resumed."""

_RUN_FILES = ("result.json", "eval.csv", "train.csv")
_EVAL_REQUIRED = ("step", "return_mean")
LOGS = ("eval.csv", "train.csv")


class NoRunsError(Exception):
    """No result.json anywhere under the given roots."""


class DamagedRun(ValueError):
    """A completed run whose files are not what its result.json vouches for (cut, changed or missing)."""


@dataclass(frozen=True)
class Run:
    path: Path
    status: str
    algo: str
    env: str
    beta: float
    n_actors: int
    seed: int
    steps: int
    total_steps: int
    budget: dict[str, Any]
    final_return: float | None
    """Finite for a completed run (a completed run without one is unreadable), None otherwise."""
    error: str | None
    identity: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    """result.json's identity flattened to dotted keys (analysis/cells.py)."""
    evals: pd.DataFrame | None = field(default=None, compare=False, repr=False)

    @property
    def key(self) -> CellKey:
        return (self.algo, self.env, self.beta, self.n_actors)


@dataclass
class RunSet:
    """The loaded runs, plus what could not be used: ``skipped`` (unreadable run directories, not in
    ``runs``) and ``warnings`` (runs kept, but something looked wrong)."""

    roots: tuple[Path, ...]
    runs: list[Run]
    skipped: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def frame(self) -> pd.DataFrame:
        """One row per run, the run's identity and outcome."""
        columns = [
            "path",
            "algo",
            "env",
            "beta",
            "n_actors",
            "seed",
            "status",
            "final_return",
            "steps",
            "total_steps",
            "error",
        ]
        rows = [[str(r.path)] + [getattr(r, c) for c in columns[1:]] for r in self.runs]
        return pd.DataFrame(rows, columns=columns)


def recompute_final_return(evals: pd.DataFrame, total_steps: int, final_window: int) -> float:
    """The final return of eval.csv's rows, as training computed it (rdr.storage.run_record.final_return)."""
    return final_return(zip(evals["step"], evals["return_mean"]), total_steps, final_window)


def find_run_dirs(roots: Sequence[Path]) -> list[Path]:
    """Every directory under ``roots`` (at any depth, roots included) that holds result.json, through symbolic
    links as training and the sweeper follow them (rdr.storage.records.run_dirs_under)."""
    return run_dirs_under(roots)


def load_runs(roots: Sequence[str | Path], stale_after_s: float = 1800.0, now: float | None = None) -> RunSet:
    """Load every run under ``roots``. Raises NoRunsError when there is none at all."""
    roots = tuple(Path(r) for r in roots)
    dirs = find_run_dirs(roots)
    if not dirs:
        where = ", ".join(f"{r}{'' if r.exists() else ' (does not exist)'}" for r in roots)
        raise NoRunsError(f"no run directories (directories holding result.json) under: {where}")
    now = time.time() if now is None else now
    runset = RunSet(roots=roots, runs=[])
    for path in dirs:
        try:
            run = _load_run(path, stale_after_s, now, runset.warnings)
        except (
            OSError,
            ValueError,
            KeyError,
            TypeError,
            pd.errors.ParserError,
            pd.errors.ParserWarning,
        ) as exc:
            runset.skipped.append(f"{path}: {type(exc).__name__}: {exc}")
            continue
        runset.runs.append(run)
    runset.runs = _dedupe(runset.runs, runset.warnings)
    return runset


def _load_run(path: Path, stale_after_s: float, now: float, flagged: list[str]) -> Run:
    result = read_record(path / RESULT)  # refused unless its status is one of STATUSES
    status = str(result.status)
    if status == Status.COMPLETED:
        damaged = completed_run_problems(path, result, only=LOGS)  # what the analysis reads
        if damaged:
            raise DamagedRun("damaged, left out of every table and figure:\n  " + "\n  ".join(damaged))
    evals = _read_evals(path / "eval.csv", flagged) if (path / "eval.csv").exists() else None
    if status == Status.COMPLETED and evals is None:
        raise FileNotFoundError("eval.csv missing in a completed run")
    if status == Status.RUNNING and now - _last_write(path) > stale_after_s:
        status = Status.INTERRUPTED.value
    budget = dict((result.config or {}).get("budget", {}))
    total_steps = int(result.total_steps)
    final_return = None
    if status == Status.COMPLETED:
        final_return = _final_return(path, result.final_return, evals, total_steps, budget, flagged)
        if not math.isfinite(final_return):
            raise ValueError(f"completed run without a finite final return ({final_return})")
    return Run(
        path=path,
        status=status,
        algo=str(result.algo),
        env=str(result.env),
        beta=float(result.beta),
        n_actors=int(result.n_actors),
        seed=int(result.seed),
        steps=int(result.steps),
        total_steps=total_steps,
        budget=budget,
        final_return=final_return,
        error=result.error,
        identity=flat_identity(result.identity),
        evals=evals,
    )


def _final_return(
    path: Path,
    stored: float | None,
    evals: pd.DataFrame,
    total_steps: int,
    budget: dict[str, Any],
    flagged: list[str],
) -> float:
    """result.json's final_return, checked against (or, when null, replaced by) eval.csv's."""
    recomputed = math.nan
    if "final_window" in budget:
        recomputed = recompute_final_return(evals, total_steps, int(budget["final_window"]))
    if stored is None:
        return recomputed
    stored = float(stored)
    if not math.isnan(recomputed) and not math.isclose(stored, recomputed, rel_tol=1e-6, abs_tol=1e-6):
        flagged.append(f"{path}: result.json final_return {stored:g} != {recomputed:g} recomputed from eval.csv")
    return stored


def _read_evals(path: Path, flagged: list[str]) -> pd.DataFrame:
    """The whole rows of eval.csv (rdr.storage.records.whole_rows): a row torn by a crash, or with a field count other
    than the header's, is left out and flagged, never read as a point."""
    header, rows, torn = whole_rows(path.read_bytes().decode(errors="replace"))
    if header is None:
        raise ValueError("eval.csv is empty")
    if torn:
        flagged.append(f"{path}: {torn} torn row(s) left out (a crash mid-write; a resume drops them too)")
    with warnings.catch_warnings():
        warnings.simplefilter("error", pd.errors.ParserWarning)
        evals = pd.read_csv(io.BytesIO(csv_text(header, rows)), index_col=False)
    missing = [c for c in _EVAL_REQUIRED if c not in evals.columns]
    if missing:
        raise ValueError(f"eval.csv lacks columns {missing}")
    for column in _EVAL_REQUIRED:
        evals[column] = pd.to_numeric(evals[column], errors="raise")
    return evals


def _last_write(path: Path) -> float:
    return max((path / name).stat().st_mtime for name in _RUN_FILES if (path / name).exists())


def _dedupe(runs: Iterable[Run], flagged: list[str]) -> list[Run]:
    """One run per (identity, seed), e.g. one experiment found in two sweeps: a completed run wins over an
    unfinished one, then the furthest along. Runs whose identities differ are all kept."""
    best: dict[tuple, Run] = {}
    for run in runs:
        slot = (cell_of(run), run.seed)
        other = best.get(slot)
        if other is None:
            best[slot] = run
            continue
        keep, drop = sorted((run, other), key=lambda r: (r.status == Status.COMPLETED, r.steps), reverse=True)
        flagged.append(f"duplicate seed {run.seed} of {describe_cell(run.key)}: using {keep.path}, "
                       f"ignoring {drop.path}")
        best[slot] = keep
    return sorted(best.values(), key=lambda r: (r.key, r.seed))


def runs_by_key(runs: Iterable[Run]) -> dict[CellKey, list[Run]]:
    """Runs grouped by the paper's cell key (algo, env, beta, n_actors)."""
    grouped: dict[CellKey, list[Run]] = {}
    for run in runs:
        grouped.setdefault(run.key, []).append(run)
    return grouped


def check_paper_cells(name: str, runs: Iterable[Run], cells: set[CellKey]) -> None:
    """Raise MixedCellError when the runs of one of ``cells`` differ in a key the table or figure does not show."""
    grouped = runs_by_key(runs)
    check_uniform(name, {key: grouped[key] for key in sorted(cells) if key in grouped}, describe_cell)


def eval_frame(runs: Iterable[Run], column: str) -> pd.DataFrame:
    """Long frame of one eval.csv column: algo, env, beta, n_actors, seed, step, value."""
    parts = []
    for run in runs:
        if run.evals is None or column not in run.evals.columns:
            continue
        parts.append(
            pd.DataFrame(
                {
                    "algo": run.algo,
                    "env": run.env,
                    "beta": run.beta,
                    "n_actors": run.n_actors,
                    "seed": run.seed,
                    "step": run.evals["step"].to_numpy(),
                    "value": pd.to_numeric(run.evals[column], errors="coerce").to_numpy(dtype=float),
                }
            )
        )
    if not parts:
        return pd.DataFrame(columns=["algo", "env", "beta", "n_actors", "seed", "step", "value"])
    frame = pd.concat(parts, ignore_index=True)
    return frame[np.isfinite(frame["value"])]
