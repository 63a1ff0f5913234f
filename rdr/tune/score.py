"""The objective's score of one run: its final return, normalised per task so tasks can be averaged."""

from __future__ import annotations

from rdr.envs.references import score_ranges

# (random policy, optimum) final return per task (config name), from the tasks' table of reference returns.
# Tasks without both take --reference TASK=LOW:HIGH; a study on one task may use the raw return.
REFERENCES: dict[str, tuple[float, float]] = score_ranges()


def normalised_return(final_return: float, reference: tuple[float, float]) -> float:
    """0 at the reference's low end (random policy), 1 at its high end (optimum): min-max over a fixed range,
    so a trial's score does not depend on which other trials ran."""
    low, high = reference
    return (final_return - low) / (high - low)
