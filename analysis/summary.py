"""Per-cell views of any sweep: run status counts, and final-return summaries grouped by any identity keys."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import pandas as pd

from analysis.cells import Grouping, check_keys, group_runs, label_value
from analysis.runs import STATUSES, RunSet
from analysis.stats import DDOF
from rdr.messages.wording import number_ranges
from rdr.storage.run_record import Status

CELL_KEYS = ("algo", "env", "beta", "n_actors")


def status_frame(runset: RunSet, by: Sequence[str] = CELL_KEYS) -> tuple[pd.DataFrame, Grouping]:
    """One row per cell (``by`` plus any key the runs differ in): runs in each status, and their seeds."""
    grouping = group_runs(runset.runs, by)
    rows = []
    for values, runs in grouping.groups.items():
        counts = Counter(r.status for r in runs)
        seeds = sorted(r.seed for r in runs)  # a range, or "seed 3": a lone number would read as a count
        seeds = number_ranges(seeds) if len(set(seeds)) > 1 else f"seed {seeds[0]}"
        rows.append([*map(_shown, values), *(counts[s] for s in STATUSES), seeds])
    return pd.DataFrame(rows, columns=[*grouping.keys, *STATUSES, "seeds"]), grouping


UNFINISHED = (Status.RUNNING, Status.INTERRUPTED)  # runs a rerun of the sweep continues from their checkpoints


def eta_line(runset: RunSet) -> str | None:
    """Time the unfinished runs still need: each run's steps left over its latest env-steps/s in eval.csv, or,
    before its first evaluation, the median rate of the runs of the same algorithm, task and actor count.
    None when every run has finished. Runs not started yet have no directory and are not counted."""
    runs = runset.frame()
    last = {str(r.path): r.evals.iloc[-1] for r in runset.runs if r.evals is not None and len(r.evals)
            and "env_steps_per_s" in r.evals.columns}
    runs["rate"] = [last[p]["env_steps_per_s"] if p in last else float("nan") for p in runs["path"]]
    runs["done"] = [max(s, int(last[p]["step"])) if p in last else s for p, s in zip(runs["path"], runs["steps"])]
    typical = runs.groupby(["algo", "env", "n_actors"])["rate"].transform("median")
    runs["rate"] = runs["rate"].fillna(typical)
    left = runs[runs["status"].isin(UNFINISHED)]
    if left.empty:
        return None
    known = left[left["rate"] > 0]
    steps = (known["total_steps"] - known["done"]).clip(lower=0)
    seconds = float((steps / known["rate"]).sum())
    running = int((left["status"] == Status.RUNNING).sum())
    line = (f"ETA: {len(left)} unfinished runs, {int(steps.sum()):,} env steps left: {_duration(seconds)} of run time "
            f"at their measured rates")
    if running:
        line += f", about {_duration(seconds / running)} with the {running} running now in parallel"
    if len(known) < len(left):
        line += f"; {len(left) - len(known)} without a measured rate not counted"
    return line


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 3600 else f"{seconds / 3600:.1f} h"


def failure_lines(runset: RunSet) -> list[str]:
    """For each failed or diverged run: its directory and the first line of its error."""
    lines = []
    for run in runset.runs:
        if run.status in (Status.FAILED, Status.DIVERGED):
            error = (run.error or "(no error recorded)").strip().splitlines()
            lines.append(f"{run.status}: {run.path}: {error[0] if error else ''}")
    return lines


def checkpoint_lines(runset: RunSet) -> list[str]:
    """For each unfinished run (not running now): its checkpoint files that fail verification, and why. A
    resume falls back to the previous good checkpoint, or refuses if there is none."""
    from rdr.storage.checkpoint import quick_check  # the training side owns the checkpoint format
    from rdr.storage.records import RunDirectory

    return [f"checkpoint failed verification: {line}" for run in runset.runs
            if run.status in (Status.INTERRUPTED, Status.FAILED, Status.DIVERGED)
            for line in quick_check(RunDirectory(run.path))]


def summary_frame(runset: RunSet, by: Sequence[str]) -> tuple[pd.DataFrame, Grouping]:
    """Final return of the completed runs grouped by ``by`` (plus any key they differ in): runs, mean,
    std (ddof = 1), min, max."""
    check_keys(runset.runs, by)
    done = [r for r in runset.runs if r.status == Status.COMPLETED]
    if not done:
        raise ValueError(f"none of the {len(runset.runs)} runs is completed (see `python -m analysis status`)")
    grouping = group_runs(done, by)
    rows = []
    for values, runs in grouping.groups.items():
        finals = pd.Series([r.final_return for r in runs], dtype=float)
        rows.append([*map(_shown, values), len(runs), finals.mean(), finals.std(ddof=DDOF), finals.min(), finals.max()])
    return pd.DataFrame(rows, columns=[*grouping.keys, "runs", "mean", "std", "min", "max"]), grouping


def _shown(value: object) -> object:
    """Numbers stay numbers (CSV keeps their precision); lists and the like become their text."""
    return value if isinstance(value, int | float | str) else label_value(value)


def frame_to_markdown(frame: pd.DataFrame, floatfmt: str = ".4g") -> str:
    def text(value: object) -> str:
        return format(value, floatfmt) if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(map(str, frame.columns)) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(text(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"
