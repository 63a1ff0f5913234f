"""Statistics over seeds and tasks: cell summaries, Welch's t-test, and rliable-style aggregates.

The aggregates follow Agarwal et al. (2021, "Deep RL at the edge of the statistical precipice"),
written with numpy/scipy: interquartile mean (IQM), the probability of improvement, and percentile
confidence intervals from a stratified bootstrap (runs resampled within each task) with a fixed seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

DDOF = 1
"""The ± of every table and band is the sample standard deviation over seeds (ddof = 1)."""


@dataclass(frozen=True)
class Summary:
    n: int
    mean: float
    std: float


def summarize(values: Sequence[float]) -> Summary:
    """Mean and sample std (ddof = 1; NaN for one value) of the finite values."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Summary(0, math.nan, math.nan)
    std = float(x.std(ddof=DDOF)) if x.size > DDOF else math.nan
    return Summary(int(x.size), float(x.mean()), std)


def welch_pvalue(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided p-value of Welch's t-test (unequal variances); NaN with fewer than 2 values a side."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.size < 2 or b.size < 2:
        return math.nan
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def minmax_references(scores: Mapping[str, np.ndarray]) -> dict[str, tuple[float, float]]:
    """Per-task (low, high) reference scores: the min and max over all the given runs of that task."""
    return {task: (float(np.min(x)), float(np.max(x))) for task, x in scores.items() if np.size(x)}


def normalised(x: np.ndarray, reference: tuple[float, float]) -> np.ndarray:
    low, high = reference
    return (np.asarray(x, dtype=float) - low) / (high - low) if high > low else np.zeros(np.shape(x))


def iqm(x: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% of all values (scipy's 25% trimmed mean)."""
    return float(stats.trim_mean(np.ravel(x), 0.25))


def probability_of_improvement(x: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> float:
    """P(X > Y): over tasks, the mean of the per-task probability that a run of X beats a run of Y
    (the Mann-Whitney U statistic over n*m, ties count one half). ``x[t]`` and ``y[t]`` are task t's runs."""
    per_task = []
    for xt, yt in zip(x, y, strict=True):
        diff = np.subtract.outer(np.asarray(xt, dtype=float), np.asarray(yt, dtype=float))
        per_task.append(np.mean((diff > 0) + 0.5 * (diff == 0)))
    return float(np.mean(per_task))


@dataclass(frozen=True)
class Estimate:
    value: float
    low: float
    high: float


def stratified_bootstrap(
    groups: Sequence[Sequence[np.ndarray]],
    statistic: Callable[..., float],
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """``statistic(*groups)`` with a percentile interval: each replicate resamples, with replacement,
    the runs of every task of every group independently (rliable's stratified independent bootstrap)."""
    rng = np.random.default_rng(seed)
    groups = [[np.asarray(t, dtype=float) for t in g] for g in groups]
    replicates = np.empty(reps)
    for i in range(reps):
        resampled = [[t[rng.integers(0, t.size, t.size)] for t in g] for g in groups]
        replicates[i] = statistic(*resampled)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(replicates, [tail, 100 - tail])
    return Estimate(statistic(*groups), float(low), float(high))
