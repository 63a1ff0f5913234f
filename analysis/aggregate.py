"""Cross-task aggregates the paper lacks, after Agarwal et al. (2021, rliable): IQM, median, mean and
optimality gap of normalised final returns, performance profiles, and P(Ours+X > X), each with a 95%
stratified bootstrap interval. Scores and their normalisation: analysis/scores.py.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis.grids import TableSpec
from analysis.runs import RunSet
from analysis.scores import ScoreSet, table_scores
from analysis.stats import (
    Estimate,
    bootstrap_replicates,
    mean_of_task_means,
    median_of_task_means,
    optimality_gap,
    percentile_interval,
    pooled_iqm,
    probability_of_improvement,
    score_profile,
    stratified_bootstrap,
)
from analysis.summary import frame_to_markdown

REPS = 2000
SEED = 0
N_TAUS = 101

STATISTICS = {
    "IQM": pooled_iqm,
    "Median": median_of_task_means,
    "Mean": mean_of_task_means,
    "Optimality gap": optimality_gap,
}
"""rliable's four interval estimates, each a function of one method's per-task score arrays."""


@dataclass(frozen=True)
class PairAggregate:
    label: str
    """"X" for one algorithm of a table (or "Ours+X > X" of a sweep), or "all" for every pair pooled
    (each (pair, task) a stratum)."""
    n_tasks: int
    iqm_base: Estimate
    iqm_ours: Estimate
    improvement: Estimate
    """P(Ours+X > X)."""
    one_run_per_task: bool = False
    """Both sides have a single run on every task: the intervals are the point estimates (nothing to resample)."""


def aggregate_table(
    spec: TableSpec, runset: RunSet, reps: int = REPS, seed: int = SEED, mode: str = "minmax"
) -> list[PairAggregate]:
    """One PairAggregate per (X, Ours+X) pair of a "baseline" table, then the pooled one."""
    if spec.marking != "baseline":
        raise ValueError(f"table {spec.number} has no baseline/Ours+X pairs to aggregate")
    return pair_aggregates(table_scores(spec, runset, mode), reps, seed, label=lambda ours, base: base)


def pair_aggregates(
    scoreset: ScoreSet, reps: int = REPS, seed: int = SEED, label: Callable[[str, str], str] | None = None
) -> list[PairAggregate]:
    """IQM of both sides and P(ours > base) for each pair of ``scoreset`` over the tasks both have run,
    then row "all" pooling every pair."""
    label = label or (lambda ours, base: f"{ours} > {base}")
    strata: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    for ours, base in scoreset.pairs:
        shared = [t for t in scoreset.tasks if t in scoreset.scores[ours] and t in scoreset.scores[base]]
        if shared:
            strata[label(ours, base)] = (
                [scoreset.scores[ours][t] for t in shared],
                [scoreset.scores[base][t] for t in shared],
            )
    if strata:
        strata["all"] = (
            [x for o, _ in strata.values() for x in o],
            [y for _, t in strata.values() for y in t],
        )
    return [
        PairAggregate(
            label=name,
            n_tasks=len(ours),
            iqm_base=stratified_bootstrap([theirs], pooled_iqm, reps, seed=seed),
            iqm_ours=stratified_bootstrap([ours], pooled_iqm, reps, seed=seed),
            improvement=stratified_bootstrap([ours, theirs], probability_of_improvement, reps, seed=seed),
            one_run_per_task=all(len(x) == 1 for x in [*ours, *theirs]),
        )
        for name, (ours, theirs) in strata.items()
    ]


def interval_estimates(scoreset: ScoreSet, reps: int = REPS, seed: int = SEED) -> pd.DataFrame:
    """Per method, IQM, median, mean and optimality gap of its scores with 95% stratified bootstrap intervals
    (one bootstrap per method, shared by the four statistics)."""
    records = []
    for method in scoreset.scores:
        tasks = scoreset.tasks_of(method)

        def all_four(resampled: list[np.ndarray]) -> list[float]:
            return [f(resampled) for f in STATISTICS.values()]

        low, high = percentile_interval(bootstrap_replicates([tasks], all_four, reps, seed))
        for i, (name, value) in enumerate(zip(STATISTICS, all_four(tasks), strict=True)):
            records.append({"method": method, "statistic": name, "value": value, "low": low[i], "high": high[i],
                            "tasks": len(tasks), "runs": sum(len(t) for t in tasks)})
    return pd.DataFrame.from_records(records)


def one_run_per_task(scoreset: ScoreSet) -> list[str]:
    """The methods with a single run on each of their tasks: the stratified bootstrap resamples nothing there, so
    their intervals are the point estimate itself, and a figure must not claim one."""
    return [m for m in scoreset.scores if all(len(x) == 1 for x in scoreset.tasks_of(m))]


def taus_for(scoreset: ScoreSet, n: int = N_TAUS) -> np.ndarray:
    """Thresholds from min(0, lowest score) to max(1, highest score)."""
    pooled = np.concatenate([x for per_task in scoreset.scores.values() for x in per_task.values()])
    return np.linspace(min(0.0, float(pooled.min())), max(1.0, float(pooled.max())), n)


def performance_profiles(
    scoreset: ScoreSet, taus: np.ndarray | None = None, reps: int = REPS, seed: int = SEED
) -> pd.DataFrame:
    """Per method and threshold tau: the fraction of runs scoring above tau (mean over tasks) with a 95%
    stratified bootstrap interval."""
    taus = taus_for(scoreset) if taus is None else np.asarray(taus, dtype=float)
    parts = []
    for method in scoreset.scores:
        tasks = scoreset.tasks_of(method)
        low, high = percentile_interval(bootstrap_replicates([tasks], lambda t: score_profile(t, taus), reps, seed))
        parts.append(pd.DataFrame({"method": method, "tau": taus, "value": score_profile(tasks, taus),
                                   "low": low, "high": high}))
    return pd.concat(parts, ignore_index=True)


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
