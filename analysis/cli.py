"""``python -m analysis``: tables, figures, summaries and status of run directories."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from analysis import (
    aggregate,
    aggregate_figures,
    curves,
    export,
    figures,
    publish,
    report,
    report_page,
    rescoring,
    scores,
    summary,
    tables,
    trajectories,
)
from analysis.cells import MixedCellError, UnknownKeyError
from analysis.grids import ACTOR_COUNT_FIGURE, CURVE_FIGURES, RDR_BETA, TABLES, GridMismatchError
from analysis.runs import NoRunsError, RunSet, load_runs
from rdr.messages import extras
from rdr.messages.wording import command_name, plural

AGGREGATE_FIGURES = ("profile", "intervals", "improvement")
"""Figures of any score set: ``figure NAME {1,2,sweep} RUNS...``."""
BASELINE_TABLES = [n for n, spec in TABLES.items() if spec.marking == "baseline"]


class UsageError(Exception):
    """A request the runs cannot answer; printed as one message, exit status 1."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=command_name("analysis", "rdr-analysis"),
                                     description="Tables, figures, summaries and status of run directories.",
                                     epilog="Each command's options: COMMAND --help.")
    sub = parser.add_subparsers(dest="command", required=True)

    def subcommand(name: str, text: str) -> argparse.ArgumentParser:
        # argparse %-formats help strings (not descriptions): a literal % must be doubled there
        return sub.add_parser(name, help=text.replace("%", "%%"), description=text)

    def command(name: str, text: str, number: dict | None = None, runs: str = "") -> argparse.ArgumentParser:
        p = subcommand(name, text)
        if number is not None:
            p.add_argument("number", **number)
        p.add_argument("runs", nargs="+", type=Path,
                       help=f"sweep roots or run directories, searched at any depth{runs}")
        p.add_argument(
            "--stale-minutes",
            type=float,
            default=30.0,
            help="a 'running' run whose files are older than this is reported as interrupted",
        )
        return p

    p = command("table", "the paper's Table I, II or III", {"type": int, "choices": sorted(TABLES)})
    p.add_argument("--format", choices=tables.FORMATS, default="markdown")
    p.add_argument("--out", type=Path, help="write here instead of stdout")
    p.add_argument("--compare-paper", action="store_true", help="add the published value and the gap in its std")
    policy_option(p)

    figure_choices = [str(n) for n in (*CURVE_FIGURES, ACTOR_COUNT_FIGURE.number)] + ["diversity", *AGGREGATE_FIGURES]
    p = command(
        "figure",
        "Fig. 3, 4 or 5, the actor-diversity curves, or an rliable-style figure of table 1 or 2 or of any sweep: "
        "`figure {profile,intervals,improvement} {1,2,sweep} RUNS...` (PNG + PDF, and CSV of the numbers)",
        {"choices": figure_choices},
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--beta", type=float, default=RDR_BETA, help="the RDR weight compared with beta = 0")
    p.add_argument("--by", default="algo,beta,n_actors", help="sweep: the keys naming a method (comma-separated)")
    p.add_argument("--task", default="env", help="sweep: the key whose values are the tasks")
    p.add_argument("--baseline", help="sweep, improvement: KEY=VALUE, e.g. beta=0: each method against the one "
                   "that differs from it only in KEY, set to VALUE")
    p.add_argument("--normalise", choices=scores.NORMALISATIONS, default="minmax",
                   help="per-task min-max, or (R - min) / (optimal - min) where the task has an optimal return")
    policy_option(p)
    bootstrap_options(p)

    p = command(
        "aggregate", "IQM and P(Ours+X > X) over the tasks of table 1 or 2", {"type": int, "choices": BASELINE_TABLES}
    )
    p.add_argument("--format", choices=("markdown", "csv"), default="markdown")
    p.add_argument("--out", type=Path, help="write here instead of stdout")
    policy_option(p)
    bootstrap_options(p)

    by_help = "comma-separated keys: dotted identity keys (algo.nu, budget.total_steps), algo, env, seed, status"
    p = command("summary", "final return of any sweep, grouped")
    p.add_argument("--by", default=",".join(summary.CELL_KEYS), help=by_help)
    p.add_argument("--format", choices=("markdown", "csv"), default="markdown")
    policy_option(p)

    p = command("status", "completed, running, interrupted, failed and diverged runs per cell")
    p.add_argument("--by", default=",".join(summary.CELL_KEYS), help=by_help)

    p = command("curves", "learning curves of any sweep: mean over seeds and a 95% bootstrap band (PNG + PDF + CSV)")
    p.add_argument("--by", default=",".join(summary.CELL_KEYS), help=by_help)
    p.add_argument("--column", default="return_mean", help="the eval.csv column (phi_cosine, action_distance, ...)")
    p.add_argument("--panel", default="env", help="one panel per value of this key")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    policy_option(p)
    bootstrap_options(p)

    text = "every actor's stored trajectories, one panel per run, baseline and RDR side by side (PNG + PDF)"
    trajectories.add_arguments(subcommand("trajectories", text))

    p = command("report", "one results page of any sweep: DIR/README.md with what was run and its cost, a table of "
                "cells per task (CIs, Welch marks, the paper's numbers), figures, per-actor scores, every cell's rerun "
                "command and every run left out; figures as PNG and numbers as CSV beside it")
    p.add_argument("--out", type=Path, required=True, help="output directory (its README.md is the page)")
    bootstrap_options(p)

    p = subcommand("publish", "copy a sweep's completed run records (result.json, eval.csv, train.csv, trajectories, "
                   ".hydra; no weights or checkpoints) and its plan into a folder to commit; never overwrites")
    p.add_argument("sweep", type=Path, help="the sweep's folder (the one holding multirun.yaml)")
    p.add_argument("--to", type=Path, required=True, help="where the records go")

    command("export", "replay the CSV files of finished runs into tracking backends, for runs that completed before "
            "the logger was added (idempotent)", runs=", and the logger overrides as launch.py takes them: "
            "logger=[tensorboard,wandb,mlflow] logger.wandb.mode=online ...")

    text = "a study of python -m rdr.tune: best trials, parameter importances, optimisation history (PNG + PDF)"
    p = subcommand("tune", text)
    p.add_argument("study", type=Path, help="a study.db, a study directory RUN_ROOT/NAME, or a run root")
    p.add_argument("--out", type=Path, required=True, help="output directory of the figures")
    p.add_argument("--top", type=int, default=5, help="best trials listed")
    return parser


def policy_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", choices=rescoring.POLICIES, default="rule",
                   help="which policy a run's returns are: "
                   + "; ".join(f"{k}: {v}" for k, v in rescoring.POLICIES.items())
                   + " (re-scored from the per-actor returns eval.csv records; docs/analysis.md)")


def bootstrap_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reps", type=int, default=aggregate.REPS, help="bootstrap replicates")
    p.add_argument("--seed", type=int, default=aggregate.SEED, help="bootstrap random state")


def _keys(text: str) -> list[str]:
    return [k.strip() for k in text.split(",") if k.strip()]


def _check_out(out: Path) -> None:
    """Refuse an output path inside a run directory (one of its ancestors holds result.json)."""
    target = out.resolve()
    for folder in (target, *target.parents):
        if (folder / "result.json").is_file():
            raise UsageError(f"--out {out} lies inside the run directory {folder}; analysis never writes there")


def _load(args: argparse.Namespace) -> RunSet:
    runset = load_runs(args.runs, stale_after_s=60 * args.stale_minutes)
    if hasattr(args, "policy"):
        runset = rescoring.rescore(runset, args.policy)
        print(rescoring.policy_label(args.policy), file=sys.stderr)
    for line in runset.skipped:
        print(f"skipped (unreadable or damaged): {line}", file=sys.stderr)
    for line in runset.warnings:
        print(f"warning: {line}", file=sys.stderr)
    if not runset.runs:
        one = len(runset.skipped) == 1
        found = "the run directory" if one else f"all {len(runset.skipped)} run directories"
        raise UsageError(f"{found} under {', '.join(map(str, args.runs))} {'is' if one else 'are'} unreadable or "
                         "damaged")
    return runset


def _emit(text: str, out: Path | None) -> None:
    if out is None:
        sys.stdout.write(text)
        return
    _check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}", file=sys.stderr)


def _table(args: argparse.Namespace, runset: RunSet) -> None:
    table = tables.build_table(TABLES[args.number], runset, compare_paper=args.compare_paper,
                               policy=args.policy)
    if args.format == "csv":
        for note in table.notes:
            print(f"note: {note}", file=sys.stderr)
    _emit(tables.render(table, args.format), args.out)


def _save(made: dict[str, Figure], out: Path, numbers: dict[str, pd.DataFrame], policy: str = "rule") -> None:
    _check_out(out)
    for stem, fig in made.items():
        if policy != "rule":
            figures.add_subtitle(fig, rescoring.policy_label(policy))
        for path in figures.save_figure(fig, out, stem):
            print(f"wrote {path}", file=sys.stderr)
    for stem, frame in numbers.items():
        frame.to_csv(out / f"{stem}.csv", index=False)
        print(f"wrote {out / f'{stem}.csv'}", file=sys.stderr)


def _figure(args: argparse.Namespace, runset: RunSet) -> None:
    if args.number in AGGREGATE_FIGURES:
        _aggregate_figure(args, runset)
        return
    if args.number == "diversity":
        made = {}
        for metric in figures.DIVERSITY_METRICS:
            try:
                made[f"diversity_{metric}"] = figures.diversity_curves(runset.runs, metric, args.beta)
            except GridMismatchError as err:  # e.g. unit_overlap in runs written before it was logged
                print(f"note: no diversity_{metric} figure: {err}", file=sys.stderr)
        if "diversity_unit_overlap" in made:
            made["diversity_mechanism"] = figures.mechanism_curves(runset.runs, args.beta)
        if not made:
            raise UsageError("no multi-actor run (at the paper's actor count) has logged any diversity metric")
    elif int(args.number) == ACTOR_COUNT_FIGURE.number:
        made = {"fig5": figures.actor_count(runset.runs, ACTOR_COUNT_FIGURE)}
    else:
        made = {f"fig{args.number}": figures.learning_curves(runset.runs, CURVE_FIGURES[int(args.number)])}
    _save(made, args.out, {}, args.policy)


def _score_set(args: argparse.Namespace, runset: RunSet) -> tuple[scores.ScoreSet, str]:
    """The scores of table 1 or 2, or of the sweep (its methods named by --by), and the figure's title."""
    if args.grid == "sweep":
        scoreset, note = scores.sweep_scores(runset.runs, _keys(args.by), args.task, args.normalise, args.baseline)
        if note:
            print(f"note: {note}", file=sys.stderr)
        return scoreset, plural(len(scoreset.tasks), "task")
    spec = TABLES[int(args.grid)]
    return scores.table_scores(spec, runset, args.normalise), f"Table {spec.paper_id}"


def _aggregate_figure(args: argparse.Namespace, runset: RunSet) -> None:
    scoreset, what = _score_set(args, runset)
    stem = f"{args.number}_{'sweep' if args.grid == 'sweep' else 'table' + args.grid}"
    single = aggregate.one_run_per_task(scoreset)
    interval = aggregate_figures.interval_caption(args.reps, single, len(scoreset.scores))
    if args.number == "profile":
        frame = aggregate.performance_profiles(scoreset, reps=args.reps, seed=args.seed)
        fig = aggregate_figures.profile_figure(frame, f"Performance profiles, {what}: {interval}", single)
    elif args.number == "intervals":
        frame = aggregate.interval_estimates(scoreset, reps=args.reps, seed=args.seed)
        fig = aggregate_figures.intervals_figure(frame, f"Aggregate scores, {what}: {interval}")
    else:
        if not scoreset.pairs:
            raise UsageError("no pairs to compare: for a sweep, name the baseline with --baseline KEY=VALUE")
        results = aggregate.pair_aggregates(scoreset, args.reps, args.seed)
        if not results:
            raise UsageError("no pair has completed runs on a common task")
        if len(results) == 2:  # one pair: its "all" row would repeat it
            results = results[:1]
        frame = aggregate_figures.improvement_frame(results)
        interval = aggregate_figures.interval_caption(
            args.reps, [r.label for r in results if r.one_run_per_task], len(results))
        fig = aggregate_figures.improvement_figure(results, f"Probability of improvement, {what}: {interval}")
    print(f"score: {scoreset.normalisation}", file=sys.stderr)
    _save({stem: fig}, args.out, {stem: frame}, args.policy)


def _curves(args: argparse.Namespace, runset: RunSet) -> None:
    made, grouping, notes = curves.build_curves(
        runset.runs, args.column, _keys(args.by), args.panel, reps=args.reps, seed=args.seed
    )
    for note in [grouping.note(), *notes]:
        if note:
            print(f"note: {note}", file=sys.stderr)
    stem = f"curves_{args.column}"
    fig = curves.curves_figure(made, args.column, args.reps)
    _save({stem: fig}, args.out, {stem: curves.curves_frame(made)}, args.policy)


def _aggregate(args: argparse.Namespace, runset: RunSet) -> None:
    spec = TABLES[args.number]
    results = aggregate.aggregate_table(spec, runset, reps=args.reps, seed=args.seed)
    if not results:
        raise UsageError(f"no (X, Ours+X) pair of table {args.number} has completed runs on a common task")
    frame = aggregate.aggregate_frame(results)
    if args.format == "csv":
        text = frame.to_csv(index=False)
    else:
        caption = f"{aggregate.caption(spec, args.reps, args.seed)} {rescoring.policy_sentence(args.policy)}"
        text = aggregate.to_markdown(results, caption)
    _emit(text, args.out)


def _summary(args: argparse.Namespace, runset: RunSet) -> None:
    try:
        frame, grouping = summary.summary_frame(runset, _keys(args.by))
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    if grouping.note():
        print(f"note: {grouping.note()}", file=sys.stderr)
    sys.stdout.write(frame.to_csv(index=False) if args.format == "csv" else summary.frame_to_markdown(frame))


def _status(args: argparse.Namespace, runset: RunSet) -> None:
    frame, grouping = summary.status_frame(runset, _keys(args.by))
    if grouping.note():
        print(f"note: {grouping.note()}", file=sys.stderr)
    sys.stdout.write(summary.frame_to_markdown(frame))
    totals = ", ".join(f"{frame[s].sum()} {s}" for s in summary.STATUSES)
    skipped = plural(len(runset.skipped), "unreadable run directory", "unreadable run directories")
    print(f"\n{plural(len(runset.runs), 'run')}: {totals}; {skipped} skipped")
    eta = summary.eta_line(runset)
    if eta:
        print(eta)
    failures = summary.failure_lines(runset) + summary.checkpoint_lines(runset)
    if failures:
        print("\n" + "\n".join(failures))


def _report(args: argparse.Namespace, runset: RunSet) -> None:
    _check_out(args.out)
    made = report.build_report([str(r) for r in args.runs], args.out, runset, args.reps, args.seed)
    for path in report.write_report(made, report_page.render(made), report_page.cells_frame(made)):
        print(f"wrote {path}", file=sys.stderr)


_COMMANDS = {
    "table": _table,
    "figure": _figure,
    "aggregate": _aggregate,
    "summary": _summary,
    "status": _status,
    "curves": _curves,
    "export": export.export,
    "report": _report,
}


def _take_grid(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``figure profile 1 RUNS``: the first positional after the figure's name is the grid."""
    grids = [*map(str, BASELINE_TABLES), "sweep"]
    if len(args.runs) < 2 or str(args.runs[0]) not in grids:
        parser.error(f"figure {args.number} takes a grid and run roots: figure {args.number} {{{','.join(grids)}}} "
                     "RUNS...")
    args.grid, args.runs = str(args.runs[0]), args.runs[1:]


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "tune":  # reads an Optuna storage; optuna comes with the tune extra
        missing = extras.missing(f"{parser.prog} tune", "optuna", "sqlalchemy")
        if missing:
            print(f"error: {missing}", file=sys.stderr)
            return 1
        from analysis import tune_report

        return tune_report.run(args)
    if args.command == "figure" and args.number in AGGREGATE_FIGURES:
        _take_grid(parser, args)
    try:
        if args.command == "export":
            export.take_overrides(args)
        if args.command == "publish":
            print(f"{plural(publish.publish(args.sweep, args.to), 'file')} copied to {args.to}", file=sys.stderr)
            return 0
        if args.command == "trajectories":  # reads trajectory files, not the run table
            _check_out(args.out)
            return trajectories.run(args)
        _COMMANDS[args.command](args, _load(args))
    except (
        NoRunsError,
        GridMismatchError,
        UsageError,
        MixedCellError,
        UnknownKeyError,
        scores.ScoreError,
        curves.NoCurvesError,
        export.ExportError,
        publish.PublishError,
        OSError,  # an output that cannot be written (a full disk): the error names the file
    ) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0
