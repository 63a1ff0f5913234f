"""The paper's published numbers (Tables I-III), shipped as analysis/data/published_results.csv."""

from __future__ import annotations

import io
from functools import cache
from importlib import resources

import pandas as pd

from analysis.grids import ALGO_LABELS, ENV_LABELS

_ALGO_NAMES = {label: name for name, label in ALGO_LABELS.items()}
_ENV_NAMES = {label: name for name, label in ENV_LABELS.items()}
_TABLE_IDS = {"I": 1, "II": 2, "III": 3}

PublishedKey = tuple[str, float, str]
"""(algo, beta, env), e.g. ("darc", 0.001, "hopper")."""


@cache
def published_frame() -> pd.DataFrame:
    """The CSV with platform names added: columns table (1-3), algo, beta, env, mean, std, ..."""
    text = resources.files("analysis").joinpath("data/published_results.csv").read_text()
    frame = pd.read_csv(io.StringIO(text))
    frame["table"] = frame["table"].map(_TABLE_IDS)
    frame["algo"] = frame["method"].map(_ALGO_NAMES)
    frame["env"] = frame["env"].map(_ENV_NAMES)
    frame["beta"] = frame["beta"].astype(float)
    return frame


def published(table: int) -> dict[PublishedKey, tuple[float, float]]:
    """(mean, std) of each cell of the paper's table ``table`` (1, 2 or 3)."""
    rows = published_frame().query("table == @table")
    return {(r.algo, r.beta, r.env): (r.mean, r.std) for r in rows.itertuples()}
