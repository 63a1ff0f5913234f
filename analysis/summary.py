"""Per-cell views of any sweep: run status counts, and final-return summaries grouped by chosen keys."""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from analysis.runs import STATUSES, RunSet
from analysis.stats import DDOF

CELL_KEYS = ("algo", "env", "beta", "n_actors")


def status_frame(runset: RunSet) -> pd.DataFrame:
    """One row per cell: how many runs are in each status, and which seeds there are."""
    frame = runset.frame()
    counts = pd.crosstab([frame[k] for k in CELL_KEYS], frame["status"]).reindex(columns=list(STATUSES), fill_value=0)
    seeds = frame.groupby(list(CELL_KEYS))["seed"].agg(lambda s: ",".join(map(str, sorted(s))))
    return counts.join(seeds.rename("seeds")).reset_index()


def failure_lines(runset: RunSet) -> list[str]:
    """For each failed or diverged run: its directory and the first line of its error."""
    lines = []
    for run in runset.runs:
        if run.status in ("failed", "diverged"):
            error = (run.error or "(no error recorded)").strip().splitlines()
            lines.append(f"{run.status}: {run.path}: {error[0] if error else ''}")
    return lines


def summary_frame(runset: RunSet, by: Sequence[str]) -> pd.DataFrame:
    """Final return of the completed runs grouped by ``by``: runs, mean, std (ddof = 1), min, max."""
    frame = runset.frame()
    unknown = [k for k in by if k not in frame.columns]
    if unknown:
        raise ValueError(f"cannot group by {unknown}; choose from {', '.join(CELL_KEYS + ('seed', 'status'))}")
    done = frame[frame["status"] == "completed"]
    grouped = done.groupby(list(by))["final_return"]
    return pd.DataFrame(
        {
            "runs": grouped.size(),
            "mean": grouped.mean(),
            "std": grouped.std(ddof=DDOF),
            "min": grouped.min(),
            "max": grouped.max(),
        }
    ).reset_index()


def frame_to_markdown(frame: pd.DataFrame, floatfmt: str = ".4g") -> str:
    def text(value: object) -> str:
        return format(value, floatfmt) if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(map(str, frame.columns)) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(text(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"
