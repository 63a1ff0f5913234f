"""``python -m analysis tune STUDY``: a study of ``python -m rdr.tune``, read only.

STUDY is a study.db file or a directory holding one (RUN_ROOT/NAME/) or holding studies one level down (RUN_ROOT).
For each study: trial counts by state, the best trials with their values and run directories, the parameters'
importances, and a figure (PNG + PDF): the optimisation history (every trial's score, the best so far, pruned
trials at their last reported score), each trial's reported scores against env steps (what the pruner compared),
and the score against each searched parameter.

Importances: Optuna's fANOVA (its default evaluator) needs scikit-learn; without it, PED-ANOVA, which needs none.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import warnings
from pathlib import Path

import optuna
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from optuna.trial import FrozenTrial, TrialState

from analysis.figures import save_figure

STORAGE_FILE = "study.db"  # as rdr/tune/study.py writes it
RUNS_ATTR = "run_dirs"


class TuneError(Exception):
    """No study where one was asked for, or a storage that cannot be read."""


def find_storages(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    found = [path / STORAGE_FILE] if (path / STORAGE_FILE).is_file() else sorted(path.glob(f"*/{STORAGE_FILE}"))
    if not found:
        where = path if path.exists() else f"{path} (does not exist)"
        raise TuneError(f"no {STORAGE_FILE} in {where} or one level below: give a study of python -m rdr.tune")
    return found


def load_studies(db: Path) -> list[optuna.Study]:
    """Every study in the SQLite file, opened read-only (the analysis never writes beside the runs)."""
    url = f"sqlite:///file:{db.resolve()}?mode=ro&uri=true"
    try:
        storage = optuna.storages.RDBStorage(url, skip_table_creation=True, skip_compatibility_check=True)
        return [optuna.load_study(study_name=name, storage=storage) for name in optuna.get_all_study_names(storage)]
    except Exception as exc:  # SQLAlchemy's errors for a damaged or foreign file, Optuna's for a bad schema
        raise TuneError(f"cannot read the Optuna storage {db}: {type(exc).__name__}: {exc}") from None


def best_trials(study: optuna.Study, top: int) -> list[FrozenTrial]:
    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))]
    return sorted(done, key=lambda t: t.value, reverse=study.direction == optuna.study.StudyDirection.MAXIMIZE)[:top]


def importances(study: optuna.Study) -> tuple[dict[str, float], str]:
    """The parameters' importances and the evaluator's name, or ({}, why there are none)."""
    if importlib.util.find_spec("sklearn") is not None:
        evaluator = optuna.importance.FanovaImportanceEvaluator(seed=0)
    else:
        evaluator = optuna.importance.PedAnovaImportanceEvaluator()
    name = type(evaluator).__name__.replace("ImportanceEvaluator", "")
    if len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))) < 2:
        return {}, "needs two completed trials"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # PED-ANOVA warns about small studies; the table says how many trials
            return dict(optuna.importance.get_param_importances(study, evaluator=evaluator)), name
    except (ValueError, RuntimeError) as exc:
        return {}, f"{name}: {exc}"


def report(study: optuna.Study, top: int) -> str:
    trials = study.get_trials(deepcopy=False)
    counts = ", ".join(f"{sum(t.state == s for t in trials)} {s.name.lower()}" for s in TrialState)
    lines = [f"## study {study.study_name}: {len(trials)} trials ({counts})", ""]
    best = best_trials(study, top)
    if best:
        keys = sorted({k for t in best for k in t.params})
        lines += ["| trial | score | " + " | ".join(keys) + " | runs |", "|---" * (len(keys) + 3) + "|"]
        for t in best:
            values = " | ".join(_fmt(t.params.get(k)) for k in keys)
            runs = "<br>".join(t.user_attrs.get(RUNS_ATTR, []))
            lines.append(f"| {t.number} | {t.value:.4f} | {values} | {runs} |")
    else:
        lines.append("no completed trial yet")
    found, evaluator = importances(study)
    lines += ["", f"parameter importances ({evaluator}):" if found else f"parameter importances: none ({evaluator})"]
    lines += [f"  {k}: {v:.3f}" for k, v in found.items()]
    return "\n".join(lines) + "\n"


def _fmt(value: object) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def last_report(trial: FrozenTrial) -> tuple[int, float] | None:
    if not trial.intermediate_values:
        return None
    step = max(trial.intermediate_values)
    return step, trial.intermediate_values[step]


def history_figure(study: optuna.Study) -> Figure:
    """Optimisation history, reported scores against steps, and the score against each searched parameter."""
    trials = study.get_trials(deepcopy=False)
    done = [t for t in trials if t.state == TrialState.COMPLETE]
    pruned = [t for t in trials if t.state == TrialState.PRUNED and last_report(t)]
    keys = sorted({k for t in done + pruned for k in t.params})
    fig = Figure(figsize=(4.2 * (2 + len(keys)), 3.6), layout="constrained")
    axes = fig.subplots(1, 2 + len(keys), squeeze=False)[0]
    history, steps = axes[0], axes[1]
    maximise = study.direction == optuna.study.StudyDirection.MAXIMIZE
    if done:
        history.scatter([t.number for t in done], [t.value for t in done], color="C0", label="completed", zorder=3)
        best, running = [], -math.inf if maximise else math.inf
        for t in sorted(done, key=lambda t: t.number):
            running = max(running, t.value) if maximise else min(running, t.value)
            best.append((t.number, running))
        history.step(*zip(*best), where="post", color="C1", label="best so far")
    if pruned:
        history.scatter([t.number for t in pruned], [last_report(t)[1] for t in pruned], marker="x", color="0.5",
                        label="pruned (last report)", zorder=3)
    history.set(xlabel="trial", ylabel="score", title="optimisation history")
    history.xaxis.set_major_locator(MaxNLocator(integer=True))  # trials are numbered
    # (trials, their line's label and style in the pruner's panel, their marks' label and style in a parameter's)
    groups = ((done, "completed", dict(color="C0", alpha=0.6, marker="."), "completed", dict(color="C0", marker="o")),
              (pruned, "pruned", dict(color="0.5", ls="--", marker="x"), "pruned (last report)",
               dict(color="0.5", marker="x")))
    for group, label, line, _, _ in groups:
        for i, t in enumerate(group):
            x, y = zip(*sorted(t.intermediate_values.items())) if t.intermediate_values else ((), ())
            steps.plot(x, y, markevery=[-1] if x else None, label=label if i == 0 else "_nolegend_", **line)
    steps.set(xlabel="env steps (summed over a trial's runs)", ylabel="reported score",
              title="evaluations seen by the pruner")
    for ax, key in zip(axes[2:], keys):
        for group, _, _, label, marks in groups:
            points = [(t.params[key], t.value if t.state == TrialState.COMPLETE else last_report(t)[1])
                      for t in group if key in t.params]
            if points:
                ax.scatter(*zip(*points), label=label, **marks)
        distribution = next(t.distributions[key] for t in done + pruned if key in t.params)
        if getattr(distribution, "log", False):
            ax.set_xscale("log")
        ax.set(xlabel=key, ylabel="score", title=f"score against {key}")
    for ax in axes:  # every panel says which marks are which
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
    fig.suptitle(f"study {study.study_name}")
    return fig


def run(args: argparse.Namespace) -> int:
    """Print every study found and draw its figure; 1 with a message when there is none or it is unreadable."""
    import sys

    try:
        found = [s for db in find_storages(args.study) for s in load_studies(db)]
    except TuneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if not found:
        print(f"error: {args.study} holds no study", file=sys.stderr)
        return 1
    for study in found:
        sys.stdout.write(report(study, args.top) + "\n")
        for path in save_figure(history_figure(study), args.out, f"tune_{study.study_name}"):
            print(f"wrote {path}", file=sys.stderr)
    return 0
