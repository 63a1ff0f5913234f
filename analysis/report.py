"""``python -m analysis report RUNS... --out DIR``: one self-contained results page of any sweep.

It writes DIR/README.md (Markdown), the figures it shows as PNG and the numbers as CSV beside it. The page is
a function of the records alone: the same records give a byte-identical README.md (no timestamp of its own, run
paths relative to DIR, the figures saved without a date). Sections and their rules: analysis/report_page.py;
the cells' statistics: analysis/report_cells.py; the sweep's plan: analysis/sweep_plan.py.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import aggregate, aggregate_figures, curves, figures, scores
from analysis.cells import MixedCellError, label_value
from analysis.grids import RDR_BETA, GridMismatchError, algo_label, env_label
from analysis.layout import fit_text
from analysis.provenance import Provenance, final_windows, provenance
from analysis.report_cells import ReportCell, build_cells, method_name
from analysis.runs import Run, RunSet
from analysis.sweep_plan import LAUNCH, JobKey, SweepPlan, plan_of, read_plans, run_overrides
from rdr.storage.run_record import Status

README = "README.md"


@dataclass(frozen=True)
class Shown:
    """A figure of the page, the numbers it draws, and the one-line reading under it."""

    stem: str
    title: str
    figure: Figure
    numbers: pd.DataFrame
    reading: str


@dataclass(frozen=True)
class Placement:
    """Where a run directory sits in its sweep's plan: the plan, its cell there, and that cell's planned seeds."""

    plan: SweepPlan
    cell: JobKey
    seed: str
    """The run's own seed, as its overrides name it."""
    seeds: tuple[str, ...]


@dataclass
class Report:
    roots: tuple[str, ...]
    out: Path
    runset: RunSet
    plans: list[SweepPlan]
    cells: list[ReportCell]
    provenance: Provenance
    commands: dict[tuple, str]
    """ReportCell.key -> the command that reruns the cell."""
    not_started: list[tuple[SweepPlan, JobKey, list[str]]]
    """Planned jobs with no run directory: the plan, the cell's values, its seeds not started."""
    plan_problems: list[str]
    """The multirun.yaml files that could not be read, and why: their runs count the seeds found."""
    reps: int = aggregate.REPS
    seed: int = aggregate.SEED
    """The bootstrap's replicates and random state."""
    shown: list[Shown] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """Figures that could not be drawn, and why."""

    def relative(self, path: Path) -> str:
        return Path(os.path.relpath(path.resolve(), self.out.resolve())).as_posix()


def build_report(roots: Sequence[str], out: Path, runset: RunSet, reps: int = aggregate.REPS,
                 seed: int = aggregate.SEED) -> Report:
    plan_problems: list[str] = []
    plans = read_plans([Path(r) for r in roots], plan_problems)
    places = [r.path for r in runset.runs] + [skipped_path(line) for line in runset.skipped]
    placed = {path: where for path in places if (where := _placement(path, plans)) is not None}
    planned = {path: tuple(map(int, where.seeds)) for path, where in placed.items()}
    cells = build_cells(runset.runs, planned, reps, seed)
    report = Report(tuple(roots), out, runset, plans, cells, provenance(runset.runs),
                    {cell.key: _command(cell, placed) for cell in cells}, _not_started(plans, placed), plan_problems,
                    reps, seed)
    _add_figures(report, reps, seed)
    return report


def skipped_path(line: str) -> Path:
    """The run directory a RunSet.skipped line names (it starts with "PATH: ")."""
    return Path(line.partition(": ")[0])


def _placement(run_dir: Path, plans: Sequence[SweepPlan]) -> Placement | None:
    """The run's place in the plan whose folder holds it; None for a run outside every plan (or without the
    overrides it was launched with, or with overrides no planned job has)."""
    plan, overrides = plan_of(run_dir, plans), run_overrides(run_dir)
    if plan is None or overrides is None:
        return None
    cell = plan.cell_of(overrides)
    seeds, seed = plan.seeds.get(cell), overrides.get("seed", "")
    if seeds is None or seed not in seeds:
        return None
    return Placement(plan, cell, seed, tuple(seeds))


def _command(cell: ReportCell, placed: dict[Path, Placement]) -> str:
    """The cell's rerun command: its plan's, or one built from its runs' own overrides."""
    where = placed.get(cell.runs[0].path)
    if where is not None:
        return where.plan.rerun_command(where.cell)
    overrides = run_overrides(cell.runs[0].path)
    if overrides is None:
        return "(no .hydra/overrides.yaml: the launch command is not recorded)"
    seeds = ",".join(str(r.seed) for r in cell.runs)
    line = [f"{k}={v}" for k, v in overrides.items() if k != "seed"] + [f"seed={seeds}"]
    return " ".join([LAUNCH, *(["-m"] if len(cell.runs) > 1 else []), *line])


def _not_started(plans: Sequence[SweepPlan], placed: dict[Path, Placement]) -> list[tuple[SweepPlan, JobKey,
                                                                                          list[str]]]:
    """The planned jobs with no run directory at all (an unreadable one counts as started: it is listed apart)."""
    started = {(id(where.plan), where.cell, where.seed) for where in placed.values()}
    return [(plan, key, left) for plan in plans for key, seeds in plan.seeds.items()
            if (left := [s for s in seeds if (id(plan), key, s) not in started])]


def _add_figures(report: Report, reps: int, seed: int) -> None:
    """Per task the learning curves, then the aggregate and the mechanism figures; a figure the runs cannot give
    becomes a note saying why."""
    done = [r for r in report.runset.runs if r.status == Status.COMPLETED]
    for env in sorted({r.env for r in done}):
        report.shown.append(_curves(env, [r for r in done if r.env == env], reps, seed))
    for what, draw in (("The aggregate scores", lambda: _iqm(done, reps, seed)),
                       ("The probability of improvement", lambda: _improvement(done, reps, seed)),
                       ("The mechanism figure", lambda: _mechanism(done))):
        try:
            report.shown.append(draw())
        except (scores.ScoreError, GridMismatchError, MixedCellError, curves.NoCurvesError) as err:
            report.notes.append(f"{what}: not drawn: {err}")


def _curves(env: str, runs: list[Run], reps: int, seed: int) -> Shown:
    made, _, _ = curves.build_curves(runs, "return_mean", ["beta"], panel="algo", reps=reps, seed=seed)
    symlog = curves.spans_decades(made)
    fig = curves.curves_figure(made, "return_mean", reps, symlog=symlog)
    fig.suptitle(f"{env_label(env)}: {fig.get_suptitle()}", fontsize=10)
    for ax in fig.axes:  # the panels are algorithms: named as the tables name them
        if ax.get_title().startswith("algo="):
            ax.set_title(algo_label(ax.get_title().removeprefix("algo=")), fontsize=9)
    ends = []
    for panel in dict.fromkeys(c.panel for c in made):
        ranked = sorted((c for c in made if c.panel == panel), key=lambda c: -c.mean[-1])
        name = algo_label(panel.removeprefix("algo="))
        others = "; ".join(f"{c.label}: {c.mean[-1]:.4g}" for c in ranked[1:])
        ends.append(f"{name} ends at {ranked[0].mean[-1]:.4g}" if len(ranked) == 1 else
                    f"{name} ends highest at {ranked[0].label} ({ranked[0].mean[-1]:.4g}; {others})")
    windows = final_windows(runs)
    window = f" (the table's final return is the mean over the last {windows} steps' evaluations)" if windows else ""
    axis = (f"; the return axis is logarithmic beyond ±{curves.linear_threshold(made):g}, so the early returns, far "
            "lower, do not flatten the rest" if symlog else "")
    reading = (f"Mean return at the last evaluation{window}: {'; '.join(ends)}. One panel per algorithm, one line "
               f"per beta; the band is the seeds' bootstrap interval of the mean{axis}.")
    return Shown(f"curves_{env}", f"Learning curves, {env_label(env)}", fig, curves.curves_frame(made), reading)


_METHOD_KEYS = ["algo", "beta"]  # n_actors and any other differing key are added by the grouping


def _method(values: dict) -> str:
    """A method of the aggregate figures, named as its cell in the tables."""
    others = [f"{k}={label_value(v)}" for k, v in values.items() if k not in ("algo", "beta", "n_actors")]
    n_actors = values.get("n_actors")
    return method_name(values["algo"], float(values["beta"]), None if n_actors is None else int(n_actors), others)


def _iqm(runs: list[Run], reps: int, seed: int) -> Shown:
    scoreset, _ = scores.sweep_scores(runs, _METHOD_KEYS, "env", "minmax", name=_method)
    intervals = aggregate.interval_estimates(scoreset, reps, seed)
    caption = aggregate_figures.interval_caption(reps, aggregate.one_run_per_task(scoreset), len(scoreset.scores))
    top = intervals[intervals["statistic"] == "IQM"].sort_values("value", ascending=False).iloc[0]
    return Shown("aggregate_iqm", "Aggregate scores", aggregate_figures.intervals_figure(
        intervals, f"Aggregate scores: {caption}"), intervals,
        f"Scores are the {scoreset.normalisation}. The highest IQM is {top['method']}: {top['value']:.3f} "
        f"[{top['low']:.3f}, {top['high']:.3f}].")


def _improvement(runs: list[Run], reps: int, seed: int) -> Shown:
    lacking = scores.ScoreError("no RDR cell has a completed beta = 0 base on a common task")
    try:
        scoreset, _ = scores.sweep_scores(runs, _METHOD_KEYS, "env", "minmax", "beta=0", name=_method)
    except scores.ScoreError as err:  # its text names the figure command's --baseline option
        raise lacking from err
    results = aggregate.pair_aggregates(scoreset, reps, seed)
    if not results:
        raise lacking
    if len(results) == 2:  # one pair: its "all" row would repeat it
        results = results[:1]
    pooled = results[-1]
    caption = aggregate_figures.interval_caption(reps, [r.label for r in results if r.one_run_per_task], len(results))
    above = "above 0.5 beyond its interval" if pooled.improvement.low > 0.5 else \
        "below 0.5 beyond its interval" if pooled.improvement.high < 0.5 else "an interval that includes 0.5"
    over = "the one RDR cell with a base" if len(results) == 1 else f"the {len(results) - 1} RDR cells with a base"
    return Shown("aggregate_improvement", "Probability of improvement", aggregate_figures.improvement_figure(
        results, f"P(RDR > its beta = 0 base): {caption}"), aggregate_figures.improvement_frame(results),
        f"Pooled over {over}, P(RDR > base) = {pooled.improvement.value:.3f} [{pooled.improvement.low:.3f}, "
        f"{pooled.improvement.high:.3f}]: {above}.")


def _mechanism(runs: list[Run]) -> Shown:
    """Phi cosine, dead units and unit overlap over training, RDR against its base."""
    betas = sorted({r.beta for r in runs if r.beta > 0 and r.n_actors > 1})
    beta = RDR_BETA if RDR_BETA in betas else (betas[0] if betas else RDR_BETA)
    fig = figures.mechanism_curves(runs, beta)
    metrics = figures.mechanism_metrics([r for r in runs if r.n_actors > 1])
    last = {column: _last_values(runs, column) for column in metrics}
    parts = []
    for algo, env in sorted(last["phi_cosine"]):
        pairs = [f"{label.replace(', layer', ' in layer')} {values[0.0]:.3f} to {values[beta]:.3f}"
                 for column, label in metrics.items()
                 if 0.0 in (values := last[column].get((algo, env), {})) and beta in values]
        if pairs:
            parts.append(f"{algo_label(algo)} on {env_label(env)}: {', '.join(pairs)}")
    reading = (f"RDR at beta = {beta:g} against its base, from beta = 0 to RDR, the mean over seeds at the last "
               f"evaluation: {'; '.join(parts) or 'no cell has both'}. Phi is a ReLU layer's output, so a phi "
               "cosine near 0 means that on almost every state the actors' active units are disjoint "
               "(docs/behaviour.md).")
    frame = pd.DataFrame([{"algo": a, "env": e, "beta": b, **{f"{column}_last": last[column].get((a, e), {}).get(b)
                                                                for column in metrics}}
                          for (a, e), values in sorted(last["phi_cosine"].items()) for b in sorted(values)])
    return Shown("mechanism", "What RDR does to the actors", fig, frame, reading)


def _last_values(runs: list[Run], column: str) -> dict[tuple[str, str], dict[float, float]]:
    """The mean over seeds of each multi-actor cell's ``column`` at its last evaluation, by (algo, env), beta."""
    found: dict[tuple[str, str], dict[float, list[float]]] = {}
    for run in runs:
        if run.n_actors > 1 and run.evals is not None and column in run.evals.columns and len(run.evals):
            value = float(pd.to_numeric(run.evals[column], errors="coerce").iloc[-1])
            if np.isfinite(value):
                found.setdefault((run.algo, run.env), {}).setdefault(run.beta, []).append(value)
    return {key: {b: float(np.mean(v)) for b, v in by_beta.items()} for key, by_beta in found.items()}


def write_report(report: Report, text: str, cells: pd.DataFrame) -> list[Path]:
    """README.md (``text``), each figure's PNG (no date in its metadata) and CSV, and ``cells`` as cells.csv, under
    ``report.out``."""
    out = report.out
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for shown in report.shown:
        shown.figure.set_dpi(figures.SAVE_DPI)
        fit_text(shown.figure)
        shown.figure.savefig(out / f"{shown.stem}.png", dpi=figures.SAVE_DPI, metadata={"Software": None})
        shown.numbers.to_csv(out / f"{shown.stem}.csv", index=False)
        written += [out / f"{shown.stem}.png", out / f"{shown.stem}.csv"]
    cells.to_csv(out / "cells.csv", index=False)
    (out / README).write_text(text)
    return [*written, out / "cells.csv", out / README]
