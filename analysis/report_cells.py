"""The numbers of a results page: one entry per cell of any sweep, with its statistics, its base and the paper's.

A cell is the runs that differ only in seed (analysis/cells.py), grouped by algorithm, task, beta and actor
count first. Each cell's base is the cell that differs from it in beta alone, at beta = 0. "Beyond the CI" means
the 95% bootstrap interval of the difference of the two cells' mean final returns (seeds resampled within each
cell) excludes zero; the Welch mark (p < 0.05) is a test the paper does not make (it marks in bold the higher mean).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from analysis.aggregate import REPS, SEED
from analysis.cells import group_runs, label_value
from analysis.grids import PAPER_N_ACTORS, algo_label
from analysis.paper import published_frame
from analysis.rescoring import rescore_run
from analysis.runs import Run
from analysis.stats import Estimate, stratified_bootstrap, summarize, welch_pvalue
from analysis.tables import ALPHA
from rdr.storage.run_record import Status

CELL_KEYS = ("env", "algo", "beta", "n_actors")
MIN_SEEDS = 3
"""The completed seeds a cell needs for a bootstrap interval and a comparison: two seeds resample to three means,
whose percentile interval is the two values themselves, not an interval of 95%."""
RESCORINGS = ("best_critic", "actor_mean")
ROMAN = {1: "I", 2: "II", 3: "III"}


@dataclass(frozen=True)
class PaperValue:
    table: str
    mean: float
    std: float


@dataclass(frozen=True)
class Comparison:
    """This cell against its base: the difference of means, its bootstrap interval, and Welch's p-value."""

    difference: Estimate
    p_value: float

    @property
    def beyond_ci(self) -> bool:
        return self.difference.low > 0 or self.difference.high < 0

    @property
    def direction(self) -> str:
        return "higher" if self.difference.value > 0 else "lower"


@dataclass(frozen=True)
class ReportCell:
    env: str
    algo: str
    beta: float
    n_actors: int
    extra: str
    """The keys besides these four in which cells differ, as key=value text ("" when none)."""
    runs: tuple[Run, ...] = field(repr=False)
    ci: Estimate | None
    """The mean final return of the completed seeds with its 95% bootstrap interval; None with fewer than
    MIN_SEEDS."""
    planned: tuple[int, ...] | None = None
    base: ReportCell | None = field(default=None, repr=False)
    comparison: Comparison | None = None
    paper: PaperValue | None = None
    rescored: dict[str, float] = field(default_factory=dict)
    """The mean final return under each re-scoring policy that differs from the rule's beyond its interval."""

    @property
    def key(self) -> tuple:
        return (self.env, self.algo, self.beta, self.n_actors, self.extra)

    @property
    def finals(self) -> np.ndarray:
        return np.array([r.final_return for r in self.runs if r.status == Status.COMPLETED], dtype=float)

    @property
    def completed_seeds(self) -> list[int]:
        return sorted(r.seed for r in self.runs if r.status == Status.COMPLETED)

    @property
    def name(self) -> str:
        return method_name(self.algo, self.beta, self.n_actors, [self.extra] if self.extra else [])


def method_name(algo: str, beta: float, n_actors: int | None = None, details: Sequence[str] = ()) -> str:
    """How the page calls a cell: "DARC + RDR, beta=0.001", with the actor count where it is not the paper's and
    any other key that tells cells apart."""
    parts = [f"{algo_label(algo)} + RDR" if beta > 0 else algo_label(algo), f"beta={label_value(beta)}"]
    if n_actors is not None and n_actors != PAPER_N_ACTORS.get(algo, n_actors):
        parts.append(f"{n_actors} actors")
    return ", ".join([*parts, *details])


def build_cells(runs: Sequence[Run], planned: Mapping[Path, tuple[int, ...]] | None = None,
                reps: int = REPS, seed: int = SEED) -> list[ReportCell]:
    """Every cell of ``runs``, with its base, comparison and the paper's value. ``planned`` maps a run's directory
    to the seeds its cell's plan holds."""
    grouping = group_runs(runs, CELL_KEYS)
    cells = []
    for values, cell_runs in grouping.groups.items():
        env, algo, beta, n_actors, *rest = values
        extra = ", ".join(f"{k}={label_value(v)}" for k, v in zip(grouping.added, rest, strict=True))
        ordered = tuple(sorted(cell_runs, key=lambda r: r.seed))
        plan = next((planned[r.path] for r in ordered if planned and r.path in planned), None)
        cell = ReportCell(env, algo, float(beta), int(n_actors), extra, ordered, None, plan)
        ci = _mean_interval(cell.finals, reps, seed)
        cells.append(replace(cell, ci=ci, paper=_paper_value(cell), rescored=_rescored(cell, ci)))
    by_key = {c.key: c for c in cells}
    return [_with_base(c, by_key.get((c.env, c.algo, 0.0, c.n_actors, c.extra)), reps, seed) for c in cells]


def _mean_interval(values: np.ndarray, reps: int, seed: int) -> Estimate | None:
    if len(values) < MIN_SEEDS:
        return None
    return stratified_bootstrap([[values]], lambda tasks: float(np.mean(tasks[0])), reps=reps, seed=seed)


def _with_base(cell: ReportCell, base: ReportCell | None, reps: int, seed: int) -> ReportCell:
    if base is None or base is cell or cell.beta == 0:
        return cell
    mine, theirs = cell.finals, base.finals
    if len(mine) < MIN_SEEDS or len(theirs) < MIN_SEEDS:
        return replace(cell, base=base)
    difference = stratified_bootstrap(
        [[mine], [theirs]], lambda a, b: float(np.mean(a[0]) - np.mean(b[0])), reps=reps, seed=seed)
    return replace(cell, base=base, comparison=Comparison(difference, welch_pvalue(mine, theirs)))


def _paper_value(cell: ReportCell) -> PaperValue | None:
    """The published cell of the same method, task and beta, at the paper's actor count, with no other key."""
    if cell.extra or cell.n_actors != PAPER_N_ACTORS.get(cell.algo):
        return None
    frame = published_frame()
    rows = frame[(frame.algo == cell.algo) & (frame.env == cell.env) & np.isclose(frame.beta, cell.beta)]
    if rows.empty:
        return None
    row = rows.sort_values("table").iloc[0]
    return PaperValue(ROMAN[int(row.table)], float(row["mean"]), float(row["std"]))


def _rescored(cell: ReportCell, ci: Estimate | None) -> dict[str, float]:
    """The re-scoring policies whose mean final return lies outside the rule's interval (multi-actor cells)."""
    if cell.n_actors < 2 or ci is None:
        return {}
    found = {}
    for policy in RESCORINGS:
        runs = [rescore_run(r, policy) for r in cell.runs if r.status == Status.COMPLETED]
        values = [r.final_return for r in runs if r.status == Status.COMPLETED]
        if len(values) == len(runs):
            mean = summarize(values).mean
            if not ci.low <= mean <= ci.high:
                found[policy] = mean
    return found


def significant(comparison: Comparison | None) -> bool:
    return comparison is not None and not math.isnan(comparison.p_value) and comparison.p_value < ALPHA
