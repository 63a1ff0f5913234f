"""rliable-style figures: performance profiles, interval estimates, probability of improvement.

Each figure is drawn from the frame of numbers analysis/aggregate.py computes (also written as CSV
beside the figure), so what is plotted is exactly what is tested.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis.aggregate import STATISTICS, PairAggregate
from analysis.layout import figure_legend, new_figure

_INTERVAL_HEIGHT = 0.32  # inches per method row
_SCORE_PAD = 0.04  # of the score axis's span, beyond [0, 1]: a mark at exactly 0 or 1 is drawn off the frame
_NAMED = 3  # methods without an interval named in the title; more are counted


def interval_caption(reps: int, without: Sequence[str], total: int) -> str:
    """What the figure's intervals are, for its title: `without` are the methods (or pairs) that have none (one
    run per task) out of `total`."""
    if total and len(without) == total:
        return "one run per task, so no bootstrap intervals"
    text = f"95% stratified bootstrap intervals ({reps} replicates)"
    if not without:
        return text
    named = ", ".join(without) if len(without) <= _NAMED else f"{len(without)} methods"
    return f"{text}; none for {named} (one run per task)"


def _score_axis(ax, values: Sequence[float]) -> None:
    """An x axis that holds [0, 1] and every value, with room beyond both ends for the marks drawn there."""
    low, high = min([0.0, *values]), max([1.0, *values])
    pad = _SCORE_PAD * (high - low)
    ax.set_xlim(low - pad, high + pad)


def profile_figure(frame: pd.DataFrame, title: str, without_band: Sequence[str] = ()) -> Figure:
    """One line per method: the fraction of runs with score > tau, and its bootstrap band (none for the methods
    in `without_band`, which have one run per task)."""
    methods = list(dict.fromkeys(frame["method"]))
    fig = new_figure(5.0, 3.4 + 0.18 * len(methods))
    ax = fig.subplots()
    for i, method in enumerate(methods):
        sel = frame[frame["method"] == method]
        ax.plot(sel["tau"], sel["value"], color=f"C{i % 10}", label=method)
        if method not in without_band:
            ax.fill_between(sel["tau"], sel["low"], sel["high"], color=f"C{i % 10}", alpha=0.2, linewidth=0)
    ax.set_xlabel(r"normalised score $\tau$")
    ax.set_ylabel(r"fraction of runs with score > $\tau$")
    ax.set_ylim(-0.02, 1.02)
    fig.suptitle(title, fontsize=10)
    figure_legend(fig, *ax.get_legend_handles_labels(), fontsize=7)
    return fig


def _interval_rows(ax, labels: Sequence[str], values, lows, highs, color_of) -> None:
    y = np.arange(len(labels))[::-1]
    for yi, label, value, low, high in zip(y, labels, values, lows, highs, strict=True):
        color = color_of(label)
        ax.barh(yi, high - low, left=low, height=0.6, color=color, alpha=0.5)
        ax.plot([value, value], [yi - 0.3, yi + 0.3], color="black", linewidth=1.5)
    ax.set_yticks(y, labels, fontsize=7)
    ax.set_ylim(-0.7, len(labels) - 0.3)


def intervals_figure(frame: pd.DataFrame, title: str) -> Figure:
    """Four panels (IQM, median, mean, optimality gap): per method a bar over its 95% interval, a tick at
    the point estimate."""
    methods = list(dict.fromkeys(frame["method"]))
    colors = {m: f"C{i % 10}" for i, m in enumerate(methods)}
    fig = new_figure(10.0, 1.2 + _INTERVAL_HEIGHT * len(methods))
    axes = fig.subplots(1, len(STATISTICS), sharey=True)
    for ax, name in zip(axes, STATISTICS, strict=True):
        sel = frame[frame["statistic"] == name].set_index("method").loc[methods]
        _interval_rows(ax, methods, sel["value"], sel["low"], sel["high"], colors.get)
        _score_axis(ax, [*sel["value"], *sel["low"], *sel["high"]])
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("normalised score")
    fig.suptitle(title, fontsize=10)
    return fig


def improvement_figure(results: Sequence[PairAggregate], title: str) -> Figure:
    """Per pair, P(ours > base) with its 95% interval; the dashed line at 0.5 is no difference."""
    labels = [r.label for r in results]
    fig = new_figure(5.0, 1.4 + _INTERVAL_HEIGHT * len(labels))
    ax = fig.subplots()
    estimates = [r.improvement for r in results]
    _interval_rows(ax, labels, [e.value for e in estimates], [e.low for e in estimates],
                   [e.high for e in estimates], lambda label: "C7" if label == "all" else "C0")
    ax.axvline(0.5, color="0.4", linestyle="--", linewidth=1)
    _score_axis(ax, [])  # a probability: [0, 1]
    ax.set_xlabel("probability of improvement")
    fig.suptitle(title, fontsize=10)
    return fig


def improvement_frame(results: Sequence[PairAggregate]) -> pd.DataFrame:
    return pd.DataFrame.from_records(
        {"pair": r.label, "strata": r.n_tasks, "value": r.improvement.value, "low": r.improvement.low,
         "high": r.improvement.high}
        for r in results
    )
