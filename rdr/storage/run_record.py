"""What a run's result.json says of the run, and the rules that read it, each written once for training and the
analysis alike (this module imports neither the algorithms nor torch):

Status        the one list of the statuses a record holds. Training writes it, the dry run and the sweeper read it
              to skip or resume, the trackers close their runs with it, the analysis counts it. A str enum, so a
              record holds the same bytes as when it held plain strings, and a status read back equals its member.
final_return  the final-window rule: a run's result is the mean evaluation return of its last `final_window` steps.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from enum import Enum

import numpy as np


class Status(str, Enum):
    """How a run stands, in the order the analysis shows them."""

    COMPLETED = "completed"  # reached the budget: agent.pt holds the trained networks, final_return the result
    RUNNING = "running"  # training now, or its process died before it could record how it ended
    # A preemption signal or Ctrl-C stopped it (a checkpoint saved where it arrived; a second Ctrl-C: at the last
    # one); a rerun resumes. The analysis also reads a "running" record whose files went stale as interrupted.
    INTERRUPTED = "interrupted"
    FAILED = "failed"  # any other error; a rerun resumes from the last checkpoint
    DIVERGED = "diverged"  # a loss or a parameter became NaN or infinite; skipped unless retry= is given
    PRUNED = "pruned"  # stopped early by the tuner's pruner (rdr.tune): not a result

    __str__ = str.__str__  # "completed" in messages and f-strings on every Python, not "Status.COMPLETED"


ENDED = (Status.COMPLETED, Status.PRUNED)  # a run that will not train again: every row it logged is final


def in_final_window(step: float, total_steps: int, final_window: int) -> bool:
    """Whether an evaluation at env step `step` is one the final return averages: one of the budget's last
    `final_window` steps (the paper: the last 100k of 1M)."""
    return step > total_steps - final_window


def final_return(evaluations: Iterable[tuple[float, float | str]], total_steps: int, final_window: int) -> float:
    """The mean of the returns of the evaluations (step, return_mean) in the final window; NaN if none is there.
    The loop, the check of a completed record against its eval.csv and the analysis all compute it here, so they
    agree to the bit: one numpy mean of the same floats in the same order (a NaN return makes it NaN)."""
    window = [float(ret) for step, ret in evaluations if in_final_window(step, total_steps, final_window)]
    return float(np.mean(window)) if window else math.nan
