"""Learning curves of any sweep: one line per cell, grouped by any identity keys, one panel per task.

A line is the mean over a cell's completed runs (its seeds) of one eval.csv column at each evaluation
step; its band is the 95% percentile interval of a bootstrap that resamples whole runs (so a band is
the uncertainty of the mean curve, not the spread of the seeds as in Figs. 3 and 4). Runs of one cell
that reached different steps are cut to the steps all of them have, and a note says so.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis.cells import ALIASES, Grouping, group_runs, label_value
from analysis.columns import column_label
from analysis.grids import env_label
from analysis.layout import figure_legend, new_figure
from analysis.runs import Run
from analysis.stats import bootstrap_replicates, percentile_interval
from rdr.storage.run_record import Status

REPS = 2000
SEED = 0
CONFIDENCE = 0.95
_MAX_PANEL_COLUMNS = 4
_YLABEL_CHARS = 28  # a y label is wrapped to lines of this many characters: a panel is 2.8 inches tall


class NoCurvesError(Exception):
    """No completed run has a finite value of the requested column."""


@dataclass(frozen=True)
class Curve:
    panel: str
    label: str
    """The cell, as key=value pairs (the panel key left out)."""
    n_runs: int
    steps: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray


def seed_band(
    values: np.ndarray, reps: int = REPS, seed: int = SEED, confidence: float = CONFIDENCE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """values [runs, steps] -> the mean over runs at each step and its percentile bootstrap interval,
    each replicate resampling whole runs with replacement."""
    replicates = bootstrap_replicates([[values]], lambda runs: runs[0].mean(axis=0), reps, seed)
    low, high = percentile_interval(replicates, confidence)
    return values.mean(axis=0), low, high


def _series(run: Run, column: str) -> pd.Series:
    """The run's finite values of ``column``, indexed by step."""
    values = pd.to_numeric(run.evals[column], errors="coerce").to_numpy(dtype=float)
    series = pd.Series(values, index=run.evals["step"].to_numpy())
    return series[np.isfinite(series.to_numpy())]


def _canonical(key: str) -> str:
    return ALIASES.get(key, key)


def panel_title(key: str, value: object) -> str:
    return env_label(str(value)) if _canonical(key) == "env.name" else f"{key}={label_value(value)}"


def build_curves(
    runs: Sequence[Run],
    column: str,
    by: Sequence[str],
    panel: str = "env",
    reps: int = REPS,
    seed: int = SEED,
) -> tuple[list[Curve], Grouping, list[str]]:
    """The curves of ``column``, one per (panel, cell), and notes on what was cut or left out."""
    completed = [r for r in runs if r.status == Status.COMPLETED and r.evals is not None]
    having = [r for r in completed if column in r.evals.columns]
    if not having:
        columns = sorted({c for r in completed for c in r.evals.columns})
        raise NoCurvesError(
            f"no eval.csv of the {len(completed)} completed runs has a column {column!r}; "
            f"their columns: {', '.join(columns) or '(no completed run)'}"
        )
    series = {r.path: _series(r, column) for r in having}
    notes = []
    empty = [r for r in having if series[r.path].empty]
    if empty:
        notes.append(f"{len(empty)} runs have no finite {column} (e.g. single-actor runs for a diversity metric)")
    usable = [r for r in having if not series[r.path].empty]
    if not usable:
        raise NoCurvesError(f"no completed run has a finite value of {column!r}")
    keys = list(by) + ([] if _canonical(panel) in {_canonical(k) for k in by} else [panel])
    grouping = group_runs(usable, keys)
    panel_index = [_canonical(k) for k in grouping.keys].index(_canonical(panel))
    curves = []
    for values, cell_runs in grouping.groups.items():
        label = grouping.label(values, skip=[k for k in grouping.keys if _canonical(k) == _canonical(panel)])
        common = sorted(set.intersection(*(set(series[r.path].index) for r in cell_runs)))
        longest = max(len(series[r.path]) for r in cell_runs)
        if len(common) < longest:
            notes.append(
                f"{label} on {label_value(values[panel_index])}: its {len(cell_runs)} runs have "
                f"{min(len(series[r.path]) for r in cell_runs)} to {longest} evaluations; plotted the "
                f"{len(common)} steps all of them reached" + (f" (up to step {common[-1]:g})" if common else "")
            )
        if not common:
            continue
        matrix = np.stack([series[r.path].loc[common].to_numpy() for r in cell_runs])
        mean, low, high = seed_band(matrix, reps, seed)
        curves.append(
            Curve(panel_title(grouping.keys[panel_index], values[panel_index]), label, len(cell_runs),
                  np.asarray(common, dtype=float), mean, low, high)
        )
    return curves, grouping, notes


def curves_frame(curves: Sequence[Curve]) -> pd.DataFrame:
    """The plotted numbers, one row per (panel, cell, step)."""
    parts = [
        pd.DataFrame({"panel": c.panel, "cell": c.label, "runs": c.n_runs, "step": c.steps, "mean": c.mean,
                      "low": c.low, "high": c.high})
        for c in curves
    ]
    return pd.concat(parts, ignore_index=True)


def spans_decades(curves: Sequence[Curve], decades: float = 2.0) -> bool:
    """Whether the lines reach ``decades`` orders of magnitude beyond where the closest to zero ends: early
    returns far below the final ones flatten a linear axis to a line at its top."""
    ends = [abs(float(c.mean[-1])) for c in curves if len(c.mean) and np.isfinite(c.mean[-1])]
    peak = max((float(np.nanmax(np.abs(c.mean))) for c in curves if len(c.mean)), default=0.0)
    return bool(ends) and peak > 10**decades * max(min(ends), 1e-12)


def linear_threshold(curves: Sequence[Curve]) -> float:
    """The symlog axis's linear range: the power of ten below the final value closest to zero."""
    ends = [abs(float(c.mean[-1])) for c in curves if len(c.mean) and np.isfinite(c.mean[-1]) and c.mean[-1] != 0]
    return 10.0 ** math.floor(math.log10(min(ends))) if ends else 1.0


def curves_figure(curves: Sequence[Curve], column: str, reps: int = REPS, symlog: bool = False) -> Figure:
    """One panel per task (or panel value), one colour per cell across panels, one legend below; ``symlog``: the
    value axis linear near zero and logarithmic beyond (linear_threshold)."""
    panels = list(dict.fromkeys(c.panel for c in curves))
    labels = list(dict.fromkeys(c.label for c in curves))
    colors = {label: f"C{i % 10}" for i, label in enumerate(labels)}
    n_cols = min(len(panels), _MAX_PANEL_COLUMNS)
    n_rows = math.ceil(len(panels) / n_cols)
    fig = new_figure(3.6 * n_cols, 2.8 * n_rows + 0.3 * len(labels) / max(n_cols, 1) + 0.8)
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    runs_per_label: dict[str, set[int]] = {}
    for c in curves:
        runs_per_label.setdefault(c.label, set()).add(c.n_runs)
    for ax, panel in zip(axes, panels, strict=False):
        for c in (c for c in curves if c.panel == panel):
            ax.plot(c.steps, c.mean, color=colors[c.label], label=c.label)
            if c.n_runs > 1:  # one run: nothing to resample
                ax.fill_between(c.steps, c.low, c.high, color=colors[c.label], alpha=0.2, linewidth=0)
        ax.set_title(panel, fontsize=9)
        if symlog:
            ax.set_yscale("symlog", linthresh=linear_threshold(curves))
        ax.set_xlabel("environment steps")
        ax.set_ylabel(textwrap.fill(column_label(column), _YLABEL_CHARS))
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    handles = {}
    for ax in axes[: len(panels)]:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    texts = [f"{label} (n={'/'.join(map(str, sorted(runs_per_label[label])))})" for label in handles]
    figure_legend(fig, list(handles.values()), texts, fontsize=7)
    fig.suptitle(f"{column_label(column)} over training: {_band_text(curves, reps)}", fontsize=10)
    return fig


def _band_text(curves: Sequence[Curve], reps: int) -> str:
    """What the lines and bands are; a cell of one run has no band."""
    single = sum(c.n_runs == 1 for c in curves)
    if single == len(curves):
        return "one run per cell, so no bootstrap band"
    text = f"mean over seeds, {CONFIDENCE:.0%} bootstrap band ({reps} resamples of the runs)"
    return text + ("; none for the cells of one run (n=1)" if single else "")
