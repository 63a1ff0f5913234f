"""Normalised final returns per method and task: the input of every cross-task aggregate and its figures.

Two normalisations, per task:
- ``minmax``: (R - min) / (max - min) over every completed run of the figure (the paper's grid for
  Tables I and II, every run of the sweep otherwise), so scores lie in [0, 1], comparable within one
  figure only.
- ``optimal``: (R - min) / (R* - min) with R* the task's optimal return (rdr/envs/references.py),
  so 1 means optimal and the optimality gap is the gap to it; a task without R* keeps min-max, and the
  caption says which tasks did.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis.cells import ALIASES, group_runs, label_value
from analysis.grids import TableSpec, env_label
from analysis.runs import Run, RunSet
from analysis.tables import build_table
from rdr.envs.references import optimal_returns
from rdr.storage.run_record import Status

NORMALISATIONS = ("minmax", "optimal")


class ScoreError(ValueError):
    """The runs give no score set (no completed run, an unknown baseline, ...)."""


@dataclass(frozen=True)
class ScoreSet:
    """scores[method][task]: the normalised final returns of that method's runs on that task."""

    scores: dict[str, dict[str, np.ndarray]]
    tasks: tuple[str, ...]
    normalisation: str
    """How the scores were normalised, for a caption."""
    pairs: list[tuple[str, str]] = field(default_factory=list)
    """(method, its baseline) for the probability of improvement."""

    def tasks_of(self, method: str) -> list[np.ndarray]:
        return [self.scores[method][t] for t in self.tasks if self.scores[method].get(t) is not None]


def normalise(
    finals: Mapping[str, Mapping[str, np.ndarray]], mode: str = "minmax"
) -> tuple[dict[str, dict[str, np.ndarray]], str]:
    """finals[method][task] (raw final returns) -> the same nested dict of scores, and the caption text."""
    if mode not in NORMALISATIONS:
        raise ScoreError(f"unknown normalisation {mode!r}; choose from {', '.join(NORMALISATIONS)}")
    tasks = sorted({t for per_task in finals.values() for t, x in per_task.items() if np.size(x)})
    pooled = {t: np.concatenate([m[t] for m in finals.values() if np.size(m.get(t, []))]) for t in tasks}
    optimal = optimal_returns() if mode == "optimal" else {}
    references, fallback = {}, []
    for task in tasks:
        low = float(pooled[task].min())
        if task in optimal and optimal[task] > low:
            references[task] = (low, optimal[task])
        else:
            references[task] = (low, float(pooled[task].max()))
            fallback.append(task)
    scores = {
        method: {t: _scaled(x, references[t]) for t, x in per_task.items() if np.size(x)}
        for method, per_task in finals.items()
    }
    if mode == "minmax":
        text = "final return min-max normalised per task over all the figure's completed runs"
    else:
        used = [t for t in tasks if t not in fallback]
        text = (
            "final return normalised per task as (R - min) / (R* - min), R* the task's optimal return "
            f"({', '.join(f'{env_label(t)} {optimal[t]:g}' for t in used) or 'none'}), min over the figure's runs"
        )
        if fallback:
            text += f"; min-max for the tasks without R*: {', '.join(env_label(t) for t in fallback)}"
    return scores, text


def _scaled(x: np.ndarray, reference: tuple[float, float]) -> np.ndarray:
    low, high = reference
    x = np.asarray(x, dtype=float)
    return (x - low) / (high - low) if high > low else np.zeros(x.shape)


def table_scores(spec: TableSpec, runset: RunSet, mode: str = "minmax") -> ScoreSet:
    """The rows of Table I or II as methods, its tasks, and its (Ours+X, X) pairs."""
    if spec.marking != "baseline":
        raise ScoreError(f"table {spec.number} has no baseline/Ours+X pairs")
    table = build_table(spec, runset)
    finals = {
        row.label: {env: np.array(table.cell(row, env).values) for env in spec.envs if table.cell(row, env).values}
        for row in spec.rows
    }
    finals = {label: per_task for label, per_task in finals.items() if per_task}
    if not finals:
        raise ScoreError(f"no cell of table {spec.number} has a completed run")
    scores, text = normalise(finals, mode)
    pairs = [
        (row.label, base.label)
        for row in spec.rows
        if (base := spec.baseline_of(row)) is not None and row.label in scores and base.label in scores
    ]
    return ScoreSet(scores, tuple(e for e in spec.envs if any(e in s for s in scores.values())), text, pairs)


def key_values_name(values: Mapping[str, Any]) -> str:
    """A method named by its keys: "algo=darc, beta=0.001"."""
    return ", ".join(f"{k}={label_value(v)}" for k, v in values.items()) or "all runs"


def sweep_scores(
    runs: Sequence[Run], by: Sequence[str], task: str = "env", mode: str = "minmax", baseline: str | None = None,
    name: Callable[[Mapping[str, Any]], str] = key_values_name,
) -> tuple[ScoreSet, str | None]:
    """Methods = the cells of ``by`` (plus any key the runs differ in), tasks = the values of ``task``; each method
    is called what ``name`` makes of its keys' values. ``baseline`` "KEY=VALUE" pairs each method with the one that
    differs from it only in KEY, set to VALUE. Returns the score set and the grouping's note (keys added to
    ``by``), if any."""
    done = [r for r in runs if r.status == Status.COMPLETED]
    if not done:
        raise ScoreError(f"none of the {len(runs)} runs is completed")
    keys = [k for k in by if ALIASES.get(k, k) != ALIASES.get(task, task)] + [task]
    grouping = group_runs(done, keys)
    task_at = len(grouping.keys) - len(grouping.added) - 1
    method_keys = [k for i, k in enumerate(grouping.keys) if i != task_at]
    finals: dict[str, dict[str, np.ndarray]] = {}
    method_values: dict[str, tuple] = {}
    for values, cell_runs in grouping.groups.items():
        rest = tuple(v for i, v in enumerate(values) if i != task_at)
        label = name(dict(zip(method_keys, rest, strict=True)))
        finals.setdefault(label, {})[str(values[task_at])] = np.array([r.final_return for r in cell_runs])
        method_values[label] = rest
    scores, text = normalise(finals, mode)
    tasks = tuple(sorted({t for per_task in scores.values() for t in per_task}))
    pairs = _pairs(method_values, method_keys, baseline) if baseline else []
    return ScoreSet(scores, tasks, text, pairs), grouping.note()


def _pairs(method_values: dict[str, tuple], keys: list[str], baseline: str) -> list[tuple[str, str]]:
    key, sep, wanted = baseline.partition("=")
    if not sep or key not in keys:
        raise ScoreError(
            f"--baseline {baseline!r}: give KEY=VALUE with KEY one of the methods' keys ({', '.join(keys)})"
        )
    at = keys.index(key)
    taken = list(dict.fromkeys(values[at] for values in method_values.values()))
    base_value = next((v for v in taken if label_value(v) == wanted), None)
    if base_value is None:
        raise ScoreError(f"--baseline {baseline!r}: no method has {key}={wanted}; {key} takes "
                         f"{', '.join(label_value(v) for v in taken)}")
    label_of = {values: label for label, values in method_values.items()}
    pairs = []
    for label, values in method_values.items():
        base = label_of.get(values[:at] + (base_value,) + values[at + 1:])
        if values[at] != base_value and base is not None:
            pairs.append((label, base))
    if not pairs:
        raise ScoreError(f"--baseline {baseline!r}: no other method differs from a {key}={wanted} one in {key} alone")
    return pairs
