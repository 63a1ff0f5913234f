"""Cross-task aggregates the paper lacks: IQM of normalised final returns and P(Ours+X > X), with CIs.

Normalisation: per task, min-max over every completed run of the table's grid (all its rows and seeds),
so scores lie in [0, 1] and are comparable within one table only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.grids import TableSpec
from analysis.runs import RunSet
from analysis.stats import (
    Estimate,
    iqm,
    minmax_references,
    normalised,
    probability_of_improvement,
    stratified_bootstrap,
)
from analysis.summary import frame_to_markdown
from analysis.tables import build_table

REPS = 2000
SEED = 0


@dataclass(frozen=True)
class PairAggregate:
    label: str
    """"X" for one algorithm, or "all" for every pair of the table pooled (each (algo, task) a stratum)."""
    n_tasks: int
    iqm_base: Estimate
    iqm_ours: Estimate
    improvement: Estimate
    """P(Ours+X > X)."""


def _pooled_iqm(tasks: list[np.ndarray]) -> float:
    return iqm(np.concatenate(tasks))


def aggregate_table(spec: TableSpec, runset: RunSet, reps: int = REPS, seed: int = SEED) -> list[PairAggregate]:
    """One PairAggregate per (X, Ours+X) pair of a "baseline" table, then the pooled one."""
    if spec.marking != "baseline":
        raise ValueError(f"table {spec.number} has no baseline/Ours+X pairs to aggregate")
    finals = {key: np.array(cell.values) for key, cell in build_table(spec, runset).cells.items()}
    references = minmax_references(
        {env: np.concatenate([finals[(row.label, env)] for row in spec.rows]) for env in spec.envs}
    )
    strata: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    for row in spec.rows:
        base = spec.baseline_of(row)
        if base is None:
            continue
        ours, theirs = [], []
        for env in spec.envs:
            x, y = finals[(row.label, env)], finals[(base.label, env)]
            if x.size and y.size:
                ours.append(normalised(x, references[env]))
                theirs.append(normalised(y, references[env]))
        if ours:
            strata[base.label] = (ours, theirs)
    if strata:
        strata["all"] = (
            [x for o, _ in strata.values() for x in o],
            [y for _, t in strata.values() for y in t],
        )
    return [
        PairAggregate(
            label=label,
            n_tasks=len(ours),
            iqm_base=stratified_bootstrap([theirs], _pooled_iqm, reps, seed=seed),
            iqm_ours=stratified_bootstrap([ours], _pooled_iqm, reps, seed=seed),
            improvement=stratified_bootstrap([ours, theirs], probability_of_improvement, reps, seed=seed),
        )
        for label, (ours, theirs) in strata.items()
    ]


def aggregate_frame(results: list[PairAggregate]) -> pd.DataFrame:
    records = []
    for r in results:
        record: dict[str, object] = {"method": r.label, "strata": r.n_tasks}
        for name, est in (
            ("iqm_base", r.iqm_base),
            ("iqm_ours", r.iqm_ours),
            ("p_improvement", r.improvement),
        ):
            record |= {name: est.value, f"{name}_low": est.low, f"{name}_high": est.high}
        records.append(record)
    return pd.DataFrame.from_records(records)


def caption(spec: TableSpec, reps: int, seed: int) -> str:
    return (
        f"Aggregates over the tasks of table {spec.paper_id}. Score: final return min-max normalised per "
        "task over all completed runs of the table's grid. IQM: mean of the middle 50% of the pooled "
        "runs x tasks. P(Ours+X > X): mean over tasks of the probability that a run of Ours+X beats a run "
        "of X (ties count 1/2). [low, high]: 95% percentile intervals of a stratified bootstrap "
        f"({reps} replicates, seed {seed}) that resamples the runs of each task. Row 'all' pools every "
        "pair, each (algorithm, task) a stratum; strata counts the tasks (or algorithm-task pairs) where "
        "both X and Ours+X have runs."
    )


def to_markdown(results: list[PairAggregate], text: str) -> str:
    def fmt(est: Estimate) -> str:
        return f"{est.value:.3f} [{est.low:.3f}, {est.high:.3f}]"

    shown = pd.DataFrame(
        {
            "X": [r.label for r in results],
            "strata": [r.n_tasks for r in results],
            "IQM X": [fmt(r.iqm_base) for r in results],
            "IQM Ours+X": [fmt(r.iqm_ours) for r in results],
            "P(Ours+X > X)": [fmt(r.improvement) for r in results],
        }
    )
    return f"{text}\n\n{frame_to_markdown(shown)}"
