"""What a set of runs was run with and what it cost: code, packages, machines, and CPU-hours spent and estimated.

Read from each run's result.json (rdr/storage/records.py writes its provenance, rdr/storage/attempts.py every attempt).
The CPU-hours spent are each attempt's training wall time times the torch threads it ran with; the estimate is what
the dry run prices the same jobs at from the reference machine's rates (rdr/config/rates.py), so the two can be
compared for a sweep whose own runs would otherwise be the measurement.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from analysis.runs import Run
from rdr.config.rates import reference_rate
from rdr.storage.attempts import recorded, threads_of
from rdr.storage.records import RESULT, read_record
from rdr.storage.run_record import Attempt, RunRecord

PAPER_STEPS = 1_000_000
"""The paper's protocol: 1M environment steps per run (Section IV.A)."""
PAPER_WINDOW = 100_000
"""Its final return: "the average reward achieved during the final 100,000 steps" (docs/fidelity.md)."""


@dataclass(frozen=True)
class Provenance:
    commits: Counter
    """(commit, dirty) -> runs; a run trained by several attempts counts each distinct code once."""
    versions: Counter
    """The package versions as one text -> runs."""
    machines: Counter
    """hostname (platform, Python) -> attempts."""
    slurm_attempts: int
    attempts: int
    resumed: int
    """Runs trained in more than one attempt, each after the first resuming from a checkpoint."""
    restarted: int
    """Runs with a later attempt that began again at step 0 (retry=restart, or an attempt lost before its first
    checkpoint)."""
    cpu_hours: float
    estimated_cpu_hours: float | None
    """The dry run's reference estimate for the steps the same attempts trained; None when one has no rate."""


def _machine(record: RunRecord, attempt: Attempt) -> str:
    host = attempt.hostname or record.hostname
    if host is None:
        return "not recorded"
    return f"{host} ({record.platform}, Python {record.python})"


def provenance(runs: Sequence[Run]) -> Provenance:
    commits: Counter = Counter()
    versions: Counter = Counter()
    machines: Counter = Counter()
    slurm = attempts = resumed = restarted = 0
    seconds = 0.0
    estimate: float | None = 0.0
    for run in runs:
        record = read_record(run.path / RESULT)
        commits[(record.git_commit, bool(record.git_dirty))] += 1
        versions[", ".join(f"{k} {v}" for k, v in sorted((record.versions or {}).items()))] += 1
        tries = recorded(record)
        restarted += any(int(attempt.start_step or 0) == 0 for attempt in tries[1:])
        resumed += len(tries) > 1 and all(int(attempt.start_step or 0) > 0 for attempt in tries[1:])
        for attempt in tries:
            attempts += 1
            slurm += bool(attempt.slurm)
            machines[_machine(record, attempt)] += 1
            seconds += float(attempt.wall_time_s or 0.0) * threads_of(record, attempt)
            rate = reference_rate(run.algo, run.n_actors, threads_of(record, attempt))
            trained = int(attempt.steps or 0) - int(attempt.start_step or 0)
            estimate = None if rate is None or estimate is None else \
                estimate + trained / rate.steps_per_s / 3600 * rate.threads
    return Provenance(commits, versions, machines, slurm, attempts, resumed, restarted, seconds / 3600, estimate)


def paper_share(steps: int) -> str:
    """A budget as a percentage of the paper's, to the digits that matter: 1%, 0.1%, 20%."""
    return f"{100 * steps / PAPER_STEPS:.3g}%"


def final_windows(runs: Sequence[Run]) -> str:
    """The final windows the runs' budgets average their final return over, as text: "2,000" ("" if none says)."""
    windows = sorted({int(r.budget["final_window"]) for r in runs if r.budget and "final_window" in r.budget})
    return ", ".join(f"{w:,}" for w in windows)


def budget_line(budget: dict) -> str:
    """The budget, and what fraction of the paper's protocol it is."""
    steps = int(budget["total_steps"])
    fraction = "the paper's protocol" if steps == PAPER_STEPS else \
        f"{paper_share(steps)} of the paper's {PAPER_STEPS:,}-step protocol"
    return (f"`{budget.get('name', '?')}`: {steps:,} environment steps per run ({fraction}); an evaluation of "
            f"{budget.get('eval_episodes', '?')} episodes every {int(budget.get('eval_every', 0)):,} steps; the final "
            f"return is the mean evaluation return after step {steps - int(budget.get('final_window', steps)):,}")
