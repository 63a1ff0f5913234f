"""How the commands word what they print: a count with its noun in the right number, a command's name as the
user typed it (the console script or `python -m MODULE`), and the known names closest to a misspelt one."""

from __future__ import annotations

import difflib
import sys
from collections.abc import Iterable
from pathlib import Path


def plural(count: int, noun: str, many: str | None = None) -> str:
    """`1 run`, `2 runs`, `0 runs`; `many` for nouns that do not take an s (`1 is`, `2 are`: many="are")."""
    return f"{count} {noun if count == 1 else many or noun + 's'}"


def command_name(module: str, script: str) -> str:
    """`script` (e.g. rdr-render) when the process is that console script, else `python -m module`: usage lines
    and hints name the command the user typed."""
    return script if Path(sys.argv[0]).name == script else f"python -m {module}"


def closest(name: str, known: Iterable[str], n: int = 3, cutoff: float = 0.6) -> list[str]:
    """The known names most like `name` (difflib, ignoring case), best first: by the whole dotted name, then by its
    last part, so that `nuu` finds `algo.nu` and `algo.nuu` finds it too."""
    by_name = {k.lower(): k for k in sorted(set(known))}  # case aside: DARC finds darc
    found = [by_name[m] for m in _most_alike(name.lower(), by_name, n, cutoff)]
    leaf = name.rsplit(".", 1)[-1].lower()
    by_leaf = {k.rsplit(".", 1)[-1]: k for k in by_name}
    found += [by_name[by_leaf[m]] for m in _most_alike(leaf, by_leaf, n, cutoff)]
    return list(dict.fromkeys(found))[:n]


def _most_alike(word: str, candidates: Iterable[str], n: int, cutoff: float) -> list[str]:
    """difflib.get_close_matches, its equally close matches in alphabetical order (it puts them in reverse)."""
    scored = [(difflib.SequenceMatcher(None, c, word).ratio(), c) for c in candidates]
    return [c for _, c in sorted((x for x in scored if x[0] >= cutoff), key=lambda x: (-x[0], x[1]))[:n]]


def did_you_mean(name: str, known: Iterable[str], n: int = 3, cutoff: float = 0.6) -> str:
    """`; did you mean beta?` (or `beta or n_actors?`, `table1, table2 or table3?`), or "" where nothing is
    close."""
    found = closest(name, known, n, cutoff)
    if not found:
        return ""
    listed = f"{', '.join(found[:-1])} or {found[-1]}" if len(found) > 1 else found[0]
    return f"; did you mean {listed}?"


def number_ranges(numbers: Iterable[int]) -> str:
    """`0-4` for 0, 1, 2, 3, 4; `0-2, 5` for 0, 1, 2, 5: a list of seeds that cannot be read as a count."""
    ranges: list[list[int]] = []
    for n in sorted(set(numbers)):
        if ranges and n == ranges[-1][1] + 1:
            ranges[-1][1] = n
        else:
            ranges.append([n, n])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in ranges)


def duration(hours: float) -> str:
    """A time span in the unit a person plans with: `40 s`, `2.5 min`, `40 min`, `5.2 h`, `206 days` (3 significant
    digits at most; two under 10 minutes, where a sweep of short jobs is timed)."""
    if hours < 1 / 60:
        return f"{max(1, round(hours * 3600))} s"
    if hours < 1 / 6:
        return f"{hours * 60:.2g} min"
    if hours < 1:
        return f"{round(hours * 60)} min"
    if hours < 48:
        return f"{hours:.3g} h"
    days = hours / 24
    return f"{days:.3g} days" if days < 1000 else f"{days:,.0f} days"
