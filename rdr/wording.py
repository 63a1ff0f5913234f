"""How the commands word what they print: a count with its noun in the right number, and a command's name as
the user typed it (the console script or `python -m MODULE`)."""

from __future__ import annotations

import sys
from pathlib import Path


def plural(count: int, noun: str, many: str | None = None) -> str:
    """`1 run`, `2 runs`, `0 runs`; `many` for nouns that do not take an s (`1 is`, `2 are`: many="are")."""
    return f"{count} {noun if count == 1 else many or noun + 's'}"


def command_name(module: str, script: str) -> str:
    """`script` (e.g. rdr-render) when the process is that console script, else `python -m module`: usage lines
    and hints name the command the user typed."""
    return script if Path(sys.argv[0]).name == script else f"python -m {module}"
