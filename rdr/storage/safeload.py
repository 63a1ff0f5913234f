"""Reading torch files that may be damaged or not this platform's: always with torch.load(weights_only=True), and,
when that fails, an error that says what is wrong with the file, never torch's advice to load it again with
weights_only=False (which would run whatever code a tampered file holds)."""

from __future__ import annotations

import io
import pickle
import re
from pathlib import Path
from typing import Any

import torch


class Unreadable(ValueError):
    """A torch file that cannot be loaded safely; the message names the file and says why."""


def load_tensors(source: Path | bytes, name: str | Path, map_location: str | torch.device = "cpu") -> Any:
    """torch.load(weights_only=True) of a file (or of its bytes, read from the file `name`)."""
    try:
        return torch.load(io.BytesIO(source) if isinstance(source, bytes) else source, map_location=map_location,
                          weights_only=True)
    except pickle.UnpicklingError as err:
        raise Unreadable(f"{name} holds objects other than tensors, numbers, strings and containers "
                         f"({_refused_object(err)}): it was not written by this platform, or it was altered. Nothing "
                         "in it was run.") from None
    except FileNotFoundError:
        raise Unreadable(f"{name} is missing") from None
    except Exception as err:  # torch's zip reader raises RuntimeError, a cut pickle EOFError, and so on
        raise Unreadable(f"{name} cannot be read as a torch file ({type(err).__name__}: {_first_line(err)}): it was "
                         "cut short or damaged after it was written") from None


def _first_line(err: Exception) -> str:
    """The first sentence of an error (torch appends advice in later ones)."""
    text = str(err).strip()
    return (text.splitlines()[0].split(". ")[0] if text else "no detail")[:200]


def _refused_object(err: pickle.UnpicklingError) -> str:
    """The object torch's weights-only unpickler refused, named from its message (whose other lines are advice)."""
    found = re.search(r"GLOBAL ([\w.]+)", str(err))
    return f"a reference to {found.group(1)}" if found else "an object only an unrestricted unpickler would load"
