"""What a run's result.json says of how the run stands: its Status, the one list of the statuses a record holds.

Training writes the status, the dry run and the sweeper read it to skip or resume, the trackers close their runs
with it, and the analysis counts it; all of them use this enum. It is a str enum, so a record holds the same
bytes as when it held plain strings, and a status read back from a file equals its member.
"""

from __future__ import annotations

from enum import Enum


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
