"""Which runs are the same experiment: cells keyed on every stored config value that differs.

A run's identity is result.json's ``identity`` (rdr/config/identity.py, which owns the rule), flattened to dotted
keys (``algo.nu``, ``budget.total_steps``) by rdr.config.identity.flatten. Two runs are the same cell when their
identities agree apart from the keys in NOT_CELL_KEYS and the runtime-only keys, with an absent key read as
rdr.config.identity.ADDED_LATER says. A key absent from some runs and not listed there is a difference (shown as
``<absent>``): a new key is never assumed to have the value older runs happened to use.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from rdr.config.identity import absent_means, flatten, is_runtime_key

NOT_CELL_KEYS = ("seed", "sweep")
"""seed: the replicate a cell averages over; sweep: names the directory, not what the run computes."""


ALIASES = {"algo": "algo.name", "env": "env.name"}
"""Short names accepted by --by (result.json's own top-level names)."""
SHORT = {full: short for short, full in ALIASES.items()}
"""The name a key added to a grouping is shown by: the short one where there is one, as --by writes it."""

EXTRA_KEYS = ("seed", "status")
"""Keys --by accepts besides the identity's: the replicate and the run's outcome."""

ABSENT = "<absent>"


class UnknownKeyError(ValueError):
    """A --by (or --panel, --task) key that no run has."""


class MixedCellError(Exception):
    """Runs of one cell of a paper table or figure differ in a key the table does not show."""


class HasIdentity(Protocol):
    identity: Mapping[str, Any]
    seed: int
    status: str


def flat_identity(identity: Mapping[str, Any]) -> dict[str, Any]:
    """A stored identity with dotted keys (rdr.config.identity.flatten); lists become tuples and mappings (an empty
    env.kwargs, or one inside a list) JSON text, so every value is hashable."""
    return {key: _hashable(value) for key, value in flatten(identity).items()}


def _hashable(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, Mapping):  # an empty dict (e.g. env.kwargs: {}), or one inside a list
        return json.dumps(value, sort_keys=True)
    return value


def cell_identity(identity: Mapping[str, Any]) -> dict[str, Any]:
    """The flattened identity that decides the cell: NOT_CELL_KEYS and runtime-only keys (which older runs may
    store) removed, the absent keys filled as rdr.config.identity.ADDED_LATER says for its algorithm."""
    cell = {k: v for k, v in identity.items() if k not in NOT_CELL_KEYS and not is_runtime_key(k)}
    return {**absent_means(identity.get("algo.name")), **cell}


def cell_of(run: HasIdentity) -> tuple[tuple[str, Any], ...]:
    """A hashable cell key: two runs with the same key differ at most in seed (and directory)."""
    return tuple(sorted(cell_identity(run.identity).items(), key=lambda item: item[0]))


def value_of(run: HasIdentity, key: str) -> Any:
    key = ALIASES.get(key, key)
    if key == "seed":
        return run.seed
    if key == "status":
        return run.status
    if key in run.identity:
        return run.identity[key]
    return absent_means(run.identity.get("algo.name")).get(key, ABSENT)


_FIRST = ("algo.name", "env.name", "beta", "n_actors")


def _ordered(keys: Iterable[str]) -> list[str]:
    keys = set(keys)
    return [k for k in _FIRST if k in keys] + sorted(keys - set(_FIRST))


def varying_keys(runs: Sequence[HasIdentity]) -> list[str]:
    """The cell keys whose value is not the same in every run (a key some runs lack counts as differing)."""
    cells = [cell_identity(r.identity) for r in runs]
    keys = {k for c in cells for k in c}
    return _ordered(k for k in keys if len({c.get(k, ABSENT) for c in cells}) > 1)


def known_keys(runs: Sequence[HasIdentity]) -> list[str]:
    keys = {k for r in runs for k in (*r.identity, *absent_means(r.identity.get("algo.name")))}
    return _ordered(keys) + list(EXTRA_KEYS)


def check_keys(runs: Sequence[HasIdentity], keys: Sequence[str], option: str = "--by") -> None:
    """Raise UnknownKeyError naming the keys no run has, with the closest known ones and the varying ones."""
    known = set(known_keys(runs)) | set(ALIASES)
    unknown = [k for k in keys if k not in known]
    if not unknown:
        return
    hints = []
    for key in unknown:
        close = difflib.get_close_matches(key, sorted(known), n=3)
        hints.append(f"{key!r}" + (f" (did you mean {', '.join(close)}?)" if close else ""))
    varying = ", ".join(varying_keys(runs)) or "none"
    raise UnknownKeyError(
        f"cannot group by {', '.join(hints)} ({option}): no run's identity has it. Keys in which these runs "
        f"differ: {varying}; every key: dotted names from result.json's identity (e.g. algo.nu, "
        f"budget.total_steps), {', '.join(ALIASES)}, {', '.join(EXTRA_KEYS)}."
    )


def label_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return "[" + ",".join(label_value(v) for v in value) + "]"
    return str(value)


@dataclass(frozen=True)
class Grouping:
    """Runs grouped by ``keys``: the requested ones, then the keys added so that no group pools two
    configurations (``added``). ``groups`` maps each key's values (in ``keys`` order) to runs."""

    keys: tuple[str, ...]
    added: tuple[str, ...]
    groups: dict[tuple, list]

    def note(self) -> str | None:
        if not self.added:
            return None
        return (
            f"also grouped by {', '.join(self.added)}: runs that agree in the requested keys differ in "
            "these, and runs of different configurations are never pooled"
        )

    def label(self, values: tuple, skip: Sequence[str] = ()) -> str:
        """``key=value, ...`` naming a group, without the keys in ``skip`` (e.g. the panel's)."""
        parts = [f"{k}={label_value(v)}" for k, v in zip(self.keys, values, strict=True) if k not in skip]
        return ", ".join(parts) or "all runs"


def group_runs(runs: Sequence[HasIdentity], by: Sequence[str], option: str = "--by") -> Grouping:
    """Group ``runs`` by ``by``, then by more keys while the runs of one group still differ in any: each time
    the first such key (``*.name`` keys first, e.g. budget.name rather than budget.total_steps), until every
    group holds one configuration. Seed is what a group averages over unless ``by`` names it."""
    check_keys(runs, by, option)
    keys = list(by)
    while True:
        groups: dict[tuple, list] = {}
        for run in runs:
            groups.setdefault(tuple(value_of(run, k) for k in keys), []).append(run)
        named = {ALIASES.get(k, k) for k in keys}
        splitting = {k for g in groups.values() for k in varying_keys(g) if k not in named}
        if not splitting:
            break
        added = min(_ordered(splitting), key=lambda k: not k.endswith(".name"))
        keys.append(SHORT.get(added, added))
    ordered = dict(sorted(groups.items(), key=lambda item: tuple(map(_sort_key, item[0]))))
    return Grouping(tuple(keys), tuple(keys[len(by):]), ordered)


def _sort_key(value: Any) -> tuple:
    return (0, value, "") if isinstance(value, int | float) and not isinstance(value, bool) else (1, 0, str(value))


def check_uniform(name: str, cells: Mapping[Any, Sequence[Any]], describe: Any = str) -> None:
    """Raise MixedCellError when the runs of one of ``cells`` (e.g. a table cell) differ in any cell key."""
    problems = []
    for cell, runs in cells.items():
        differing = varying_keys(runs)
        if not differing:
            continue
        lines = []
        for key in differing:
            counts: dict[str, list] = {}
            for run in runs:
                counts.setdefault(label_value(value_of(run, key)), []).append(run)
            lines.append(
                f"{key}: " + "; ".join(f"{v} ({len(rs)} runs, e.g. {rs[0].path})" for v, rs in counts.items())
            )
        problems.append(f"{describe(cell)} holds runs of different configurations:\n    " + "\n    ".join(lines))
    if problems:
        raise MixedCellError(
            f"{name}: " + "\n  ".join(problems) + "\nThey are not merged: pass the roots (or run directories) of "
            "one configuration, or use `summary --by` / `curves --by` with those keys to compare them."
        )
