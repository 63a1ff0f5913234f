"""What each eval.csv column holds, in words: the axis labels and titles of the figures that plot any column."""

from __future__ import annotations

import re

LABELS = {
    "return_mean": "mean evaluation return",
    "return_std": "std of the evaluation returns",
    "wall_time_s": "wall time (s)",
    "env_steps_per_s": "environment steps per second",
    "phi_inner": "mean pairwise inner product of actor representations",
    "phi_cosine": "mean pairwise cosine of actor representations",
    "action_distance": "mean pairwise L2 distance of actions",
    "dead_frac": "fraction of dead representation units",
    "unit_overlap": "share of the used representation units that more than one actor uses",
}
NUMBERED = {  # columns with one entry per episode or per actor, numbered from 0 in the file, from 1 here
    "return": "evaluation return of episode {}",
    "dead_frac": "fraction of dead representation units of actor {}",
}


def column_label(column: str) -> str:
    """The column in words (`return_mean` -> `mean evaluation return`); an unknown one as is."""
    if column in LABELS:
        return LABELS[column]
    numbered = re.fullmatch(r"(.+)_(\d+)", column)
    if numbered and numbered[1] in NUMBERED:
        return NUMBERED[numbered[1]].format(int(numbered[2]) + 1)
    return column
