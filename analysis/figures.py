"""Figures 3-5 and the actor-diversity curves, as matplotlib Figures (no pyplot, no global state).

Every curve or point is the mean over the seeds of the completed runs, and the band is the sample
standard deviation (ddof = 1) over those seeds, as in the paper's captions.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from analysis.columns import column_label
from analysis.grids import (
    PAPER_N_ACTORS,
    ActorCountSpec,
    CurveFigureSpec,
    GridMismatchError,
    algo_label,
    check_overlap,
    env_label,
    method_label,
)
from analysis.layout import fit_text, new_figure
from analysis.runs import Run, check_paper_cells, eval_frame
from analysis.stats import DDOF, summarize
from rdr.storage.run_record import Status

DIVERSITY_METRICS = ("phi_cosine", "action_distance", "dead_frac", "unit_overlap")
MECHANISM_LABELS = {"phi_cosine": "phi cosine", "dead_frac": "dead units (phi)"}
"""The mechanism figure's columns besides the unit overlap of each hidden layer (``unit_overlap_l{l}``)."""
_COLORS = {False: "C0", True: "C3"}  # baseline, with RDR
SAVE_DPI = 150


def _band(ax: Axes, x: np.ndarray, mean: np.ndarray, std: np.ndarray, label: str, color: str, marker: str = "") -> None:
    ax.plot(x, mean, color=color, label=label, marker=marker)
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)


def _legend_or_empty(ax: Axes) -> None:
    if ax.lines:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no completed runs", ha="center", va="center", transform=ax.transAxes)


def spread(runs: Sequence[Run]) -> str:
    """What a curve's band is, as the title says it: the std over seeds only where a curve has more than one."""
    seeds = Counter(r.key for r in runs if r.status == Status.COMPLETED).values()
    if not seeds or max(seeds) < 2:
        return "one seed per curve (no spread to show)"
    fewest, most = min(seeds), max(seeds)
    return f"mean ± std over {most if fewest == most else f'{fewest}-{most}'} seeds"


def _curve_panel(ax: Axes, frame: pd.DataFrame, algo: str, env: str, betas: Sequence[float]) -> None:
    """X and Ours+X in one panel; one of them without runs is named as absent, so a lone curve is not read as a
    comparison."""
    n_actors = PAPER_N_ACTORS.get(algo)
    absent = []
    for beta in betas:
        sel = frame[(frame.algo == algo) & (frame.env == env) & (frame.beta == beta) & (frame.n_actors == n_actors)]
        if sel.empty:
            absent.append(method_label(algo, beta))
            continue
        by_step = sel.groupby("step")["value"]
        std = by_step.std(ddof=DDOF).fillna(0.0)
        _band(
            ax,
            by_step.mean().index.to_numpy(),
            by_step.mean().to_numpy(),
            std.to_numpy(),
            method_label(algo, beta),
            _COLORS[beta > 0],
        )
    ax.set_title(f"{algo_label(algo)} · {env_label(env)}", fontsize=9)
    ax.set_xlabel("environment steps")
    _legend_or_empty(ax)
    if ax.lines and absent:
        ax.text(0.02, 0.02, f"no {' or '.join(absent)} runs", transform=ax.transAxes, fontsize=7, va="bottom")


def curve_grid(
    runs: Sequence[Run], algos: Sequence[str], envs: Sequence[str], beta: float, column: str, ylabel: str
) -> Figure:
    """One panel per (algorithm row, task column): ``column`` of eval.csv over training, X against Ours+X."""
    frame = eval_frame([r for r in runs if r.status == Status.COMPLETED], column)
    fig = new_figure(3.2 * len(envs), 2.6 * len(algos))
    axes = fig.subplots(len(algos), len(envs), squeeze=False)
    for i, algo in enumerate(algos):
        for j, env in enumerate(envs):
            _curve_panel(axes[i][j], frame, algo, env, (0.0, beta))
            axes[i][j].set_ylabel(ylabel if j == 0 else "")
    return fig


def learning_curves(runs: Sequence[Run], spec: CurveFigureSpec) -> Figure:
    """Figures 3 and 4: evaluation return over training."""
    check_overlap(f"figure {spec.number}", spec.cells(), {r.key for r in runs})
    check_paper_cells(f"figure {spec.number}", runs, spec.cells())
    fig = curve_grid(runs, spec.algos, spec.envs, spec.beta, "return_mean", "episode return")
    fig.suptitle(f"Fig. {spec.number} (reproduction): episode return, {spread(runs)}")
    return fig


def _multi_actor(runs: Sequence[Run], metric: str, what: str) -> list[Run]:
    """The multi-actor runs at the paper's actor count, checked to be one configuration per cell; raises
    GridMismatchError when none of them has logged ``metric``."""
    multi = [r for r in runs if r.n_actors > 1 and r.n_actors == PAPER_N_ACTORS.get(r.algo)]
    if not multi or eval_frame(multi, metric).empty:
        raise GridMismatchError(f"no multi-actor run (at the paper's actor count) has logged {metric}")
    check_paper_cells(what, multi, {r.key for r in multi})
    return multi


def diversity_curves(runs: Sequence[Run], metric: str, beta: float) -> Figure:
    """Beyond the paper: a logged diversity metric over training for every multi-actor (algo, task) found."""
    multi = _multi_actor(runs, metric, "the diversity figure")
    algos = sorted({r.algo for r in multi})
    envs = sorted({r.env for r in multi})
    fig = curve_grid(multi, algos, envs, beta, metric, metric)
    fig.suptitle(f"Actor diversity: {column_label(metric)}, {spread(multi)}")
    return fig


def mechanism_metrics(runs: Sequence[Run]) -> dict[str, str]:
    """The eval.csv columns the mechanism figure draws, with their labels: phi cosine, dead units, and the unit
    overlap of each hidden layer the runs logged."""
    layers = sorted({c for r in runs if r.evals is not None for c in r.evals.columns if c.startswith("unit_overlap_l")},
                    key=lambda c: int(c.removeprefix("unit_overlap_l")))
    return {**MECHANISM_LABELS, **{c: f"unit overlap, layer {c.removeprefix('unit_overlap_l')}" for c in layers}}


def mechanism_curves(runs: Sequence[Run], beta: float) -> Figure:
    """What RDR does to the networks: one row per multi-actor (algo, task), one column per metric (phi cosine,
    dead phi units, the unit overlap of each hidden layer), X against Ours+X over training."""
    multi = _multi_actor(runs, "unit_overlap", "the mechanism figure")
    done = [r for r in multi if r.status == Status.COMPLETED]
    labels = mechanism_metrics(done)
    frames = {metric: eval_frame(done, metric) for metric in labels}
    cells = sorted({(r.algo, r.env) for r in multi})
    fig = new_figure(3.0 * len(labels), 2.6 * len(cells))
    axes = fig.subplots(len(cells), len(labels), squeeze=False)
    for row, (algo, env) in zip(axes, cells, strict=True):
        for ax, (metric, label) in zip(row, labels.items(), strict=True):
            _curve_panel(ax, frames[metric], algo, env, (0.0, beta))
            ax.set_title(f"{algo_label(algo)} · {env_label(env)}: {label}", fontsize=9)
    fig.suptitle("What RDR does to the actors' units: phi cosine, dead units, unit overlap per hidden layer "
                 f"(docs/behaviour.md), {spread(multi)}")
    return fig


def actor_count(runs: Sequence[Run], spec: ActorCountSpec) -> Figure:
    """Figure 5: final return against the number of actors, one panel per task."""
    check_overlap(f"figure {spec.number}", spec.cells(), {r.key for r in runs})
    check_paper_cells(f"figure {spec.number}", runs, spec.cells())
    completed = [r for r in runs if r.status == Status.COMPLETED]
    fig = new_figure(4.0 * len(spec.envs), 3.2)
    axes = fig.subplots(1, len(spec.envs), squeeze=False)[0]
    for ax, env in zip(axes, spec.envs, strict=True):
        for k, algo in enumerate(spec.algos):
            for beta in (0.0, spec.beta):
                points = []
                for n in spec.n_actors:
                    s = summarize([r.final_return for r in completed if r.key == (algo, env, beta, n)])
                    if s.n:
                        points.append((n, s.mean, 0.0 if np.isnan(s.std) else s.std))
                if points:
                    x, mean, std = map(np.array, zip(*points, strict=True))
                    _band(ax, x, mean, std, method_label(algo, beta), f"C{2 * k + (beta > 0)}", marker="o")
        ax.set_title(env_label(env))
        ax.set_xlabel("number of actors")
        ax.set_xticks(spec.n_actors)
        ax.set_ylabel("final return")
        _legend_or_empty(ax)
    fig.suptitle(f"Fig. {spec.number} (reproduction): final return against the number of actors")
    return fig


def add_subtitle(fig: Figure, text: str) -> None:
    """A line under the figure's title (the title itself if it has none)."""
    title = fig._suptitle
    if title is None:
        fig.suptitle(text, fontsize=9)
    else:
        title.set_text(f"{title.get_text()}\n{text}")


def save_figure(fig: Figure, out_dir: Path, stem: str) -> list[Path]:
    """Write ``stem``.png and ``stem``.pdf under ``out_dir``, with every text fitted inside the canvas (measured
    at the dpi of the PNG)."""
    fig.set_dpi(SAVE_DPI)
    fit_text(fig)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{stem}.png", out_dir / f"{stem}.pdf"]
    for path in paths:
        fig.savefig(path, dpi=SAVE_DPI)
    return paths
