"""How a sweep's dry run reads (rdr/commands/plan.py decides each job's state and cost): a line per job for a small
sweep, a line per cell (the jobs that differ only in their seed) for a big one unless every job is asked for, then
where the estimates come from, the totals per state, and the wall-clock time in hours or days."""

from __future__ import annotations

import os
from pathlib import Path

from rdr.commands.plan import BUSY, COMPLETED, CONFLICT, DIVERGED, NEW, REJECTED, RESUME, JobPlan
from rdr.config.rates import MEASURED_TASK
from rdr.config.rates import SOURCE as REFERENCE_SOURCE
from rdr.messages.wording import duration, number_ranges, plural

STATES = (NEW, RESUME, COMPLETED, DIVERGED, CONFLICT, BUSY, REJECTED)
REFUSED = (CONFLICT, BUSY, REJECTED)
JOB_LINES_UP_TO = 20  # a sweep of more jobs is shown by cell
LIST_JOBS = "hydra.sweeper.list_jobs=true"
STARTS_SHOWN_FROM = 0.1  # the share of the wall-clock in jobs' starts from which its line names them


def _hours(value: float | None) -> str:
    if value is None:
        return "?"
    return f"{value:,.0f}" if value >= 1000 else f"{value:.3g}"


def _total(values: list[float | None]) -> float | None:
    return None if None in values else sum(values)  # type: ignore[arg-type]


class Sources:
    """The numbers [1], [2], ... of the estimates' sources, in the order the lines first cite them."""

    def __init__(self) -> None:
        self.numbers: dict[str, int] = {}
        self.borrowed: set[str] = set()  # tasks priced at MEASURED_TASK's rates: their tags end in *

    def tag(self, plans: list[JobPlan]) -> str:
        cited = []
        for rate in (p.rate for p in plans if p.rate):
            cited.append(f"[{self.numbers.setdefault(rate.source, len(self.numbers) + 1)}]"
                         + ("*" if rate.borrowed_for else ""))
            self.borrowed.add(rate.borrowed_for)
        unknown = "[no rate known]" if any(p.runs and p.rate is None for p in plans) else ""
        return "".join(dict.fromkeys(cited)) + unknown

    def lines(self) -> list[str]:
        lines = [f"estimates from (reference = {REFERENCE_SOURCE}, rdr/config/rates.py):",
                 *(f"  [{number}] {source}" for source, number in self.numbers.items())]
        borrowed = sorted(self.borrowed - {""})
        if borrowed:
            lines.append(f"  * borrowed: the reference was measured on {MEASURED_TASK} only, not on "
                         f"{', '.join(borrowed)} (a task's speed differs with its observation size and physics)")
        return lines


def job_lines(plans: list[JobPlan], sources: Sources) -> list[str]:
    lines = []
    for plan in plans:
        detail = f"  ({plan.detail})" if plan.detail else ""
        cost = _hours(plan.cpu_hours) if plan.runs else "-"
        lines.append(f"  {plan.state_text:<24} {cost:>8} CPU-h {sources.tag([plan]):<5} {plan.run_dir}  "
                     f"{' '.join(plan.overrides)}{detail}")
    return lines


def cell_lines(plans: list[JobPlan], sources: Sources) -> list[str]:
    """One line per cell: its jobs' states, CPU-hours, estimate sources, the cell's directory and its seeds."""
    cells: dict[Path, list[JobPlan]] = {}
    for plan in plans:
        cells.setdefault(plan.run_dir.parent, []).append(plan)
    root = Path(os.path.commonpath(list(cells))) if len(cells) > 1 else next(iter(cells)).parent
    lines = [f"{plural(len(cells), 'cell')} under {root} ({LIST_JOBS} lists every job):"]
    for cell, group in cells.items():
        counts = {s: sum(p.state == s for p in group) for s in STATES}
        states = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
        cost = _hours(_total([p.cpu_hours for p in group if p.runs])) if any(p.runs for p in group) else "-"
        seeds = [p.seed for p in group if p.seed is not None]
        lines.append(f"  {states:<24} {cost:>8} CPU-h {sources.tag(group):<5} {cell.relative_to(root)}  "
                     f"seeds {number_ranges(seeds)}")
    return lines


def wall_clock(plans: list[JobPlan], launcher: str, parallel: int, start_s: float = 0.0) -> str:
    """The launcher's line: jobs run `parallel` at a time, each `start_s` seconds longer than its training
    (its start, rdr/config/rates.py), and no schedule beats the longest job or the total spread evenly. Where the starts
    are a noticeable share of the total (many short jobs), the line says so."""
    running = [p for p in plans if p.runs]
    training = [p.hours for p in running]
    head = f"launcher {launcher}, {plural(parallel, 'job')} at a time: {len(running)} to run, "
    if None in training:
        return head + "wall-clock unknown (a job has no rate)"
    if not running:
        return head + "nothing to run"
    hours = [h + start_s / 3600 for h in training]  # type: ignore[operator]
    at_once = min(parallel, len(running))
    wall = max(max(hours), sum(hours) / at_once)
    serial = f" ({duration(sum(hours))} one job at a time)" if at_once > 1 else ""
    share = len(running) * start_s / 3600 / sum(hours) if start_s else 0.0
    starts = f"; {share:.0%} of it the jobs' starts, {start_s:g} s each outside training (rdr/config/rates.py)" \
        if share >= STARTS_SHOWN_FROM else ""
    return head + f"about {duration(wall)} wall-clock{serial}{starts}"


def format_plan(plans: list[JobPlan], launcher: str, parallel: int, start_s: float = 0.0,
                every_job: bool = False) -> str:
    """The dry run's report: jobs (or cells), sources, totals per state, the launcher's wall-clock estimate."""
    sources = Sources()
    lines = [f"dry run: {plural(len(plans), 'job')}; nothing was run and no directory was created"]
    by_job = every_job or len(plans) <= JOB_LINES_UP_TO
    lines += job_lines(plans, sources) if by_job else cell_lines(plans, sources)
    lines += sources.lines()
    lines.append("totals:")
    for state in STATES:
        group = [p for p in plans if p.state == state]
        if group:
            cost = f", {_hours(_total([p.cpu_hours for p in group]))} CPU-h" if state in (NEW, RESUME) else ""
            refused = ", would be refused" if state in REFUSED else ""
            lines.append(f"  {state}: {plural(len(group), 'job')}{cost}{refused}")
    lines.append(wall_clock(plans, launcher, parallel, start_s))
    return "\n".join(lines)
