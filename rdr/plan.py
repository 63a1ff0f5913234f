"""A sweep's dry run: what each job would do and what it would cost, without running or creating anything.

The sweeper (hydra_plugins/rdr_sweeper) composes every job as for a real sweep and hands the configs
here. For each job: its run directory (Hydra's hydra.sweep.dir/subdir), its state (new, resume from
step N, completed, conflicting config, or running now in another process) and its estimated CPU-hours,
priced from the completed runs of the same algorithm, task and actor count under the same run root
(result.json's env_steps_per_s), else from the reference machine's table (rdr/rates.py).
"""

from __future__ import annotations

import fcntl
import json
import statistics
from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from rdr import checkpoint, migrate
from rdr.config import actor_count, cpu_count
from rdr.identity import RunDirectoryConflict, identity_of
from rdr.lifecycle import skip_reason
from rdr.rates import SOURCE as REFERENCE_SOURCE
from rdr.rates import Rate, reference_rate
from rdr.records import RESULT, RunDirectory
from rdr.validation import task_config
from rdr.wording import plural

NEW, RESUME, COMPLETED, DIVERGED, CONFLICT, BUSY = (
    "new", "resume", "completed", "diverged (skipped)", "conflicting config", "running now")


@dataclass(frozen=True)
class JobPlan:
    overrides: tuple[str, ...]
    run_dir: Path
    state: str
    step: int  # the step the job starts from
    total_steps: int
    rate: Rate | None  # None: completed, refused, or no rate known
    detail: str = ""

    @property
    def runs(self) -> bool:
        """Whether a real sweep would train in this job."""
        return self.state in (NEW, RESUME)

    @property
    def hours(self) -> float | None:
        """Wall-clock hours of the job alone."""
        if not self.runs:
            return 0.0
        return None if self.rate is None else (self.total_steps - self.step) / self.rate.steps_per_s / 3600

    @property
    def cpu_hours(self) -> float | None:
        return None if self.hours is None else self.hours * (self.rate.threads if self.rate else 1)

    @property
    def state_text(self) -> str:
        return f"resume from step {self.step}" if self.state == RESUME else self.state


def job_dir(cfg: DictConfig) -> Path:
    """The directory Hydra gives this job (hydra.sweep.dir/subdir, absolute as in hydra.runtime.output_dir)."""
    sweep = OmegaConf.select(cfg, "hydra.sweep")
    return (Path(sweep.dir) / str(sweep.subdir)).absolute()


def is_busy(path: Path) -> bool:
    """Whether another process holds the run's lock now (RunDirectory.lock); creates nothing."""
    lock = path / ".lock"
    if not lock.exists():
        return False
    with open(lock, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
    return False


def job_state(directory: RunDirectory, identity: dict, retry: str | None = None) -> tuple[str, int, str]:
    """(state, the step a run would start from, a detail), as rdr.lifecycle.run would decide them (its
    skip_reason for completed and diverged runs, and `retry`)."""
    try:
        stored = directory.check_identity(identity)
    except RunDirectoryConflict as err:
        return CONFLICT, 0, f"{plural(len(err.differing), 'differing key')}: " + "; ".join(err.differing)
    if is_busy(directory.path):
        return BUSY, 0, "another process trains in it; this job would be refused"
    if skip_reason(stored, retry):
        state = COMPLETED if stored.get("status") == "completed" else DIVERGED
        detail = "" if state == COMPLETED else "rerun with retry=diverged or retry=restart to train it"
        return state, int(stored.get("steps") or 0), detail
    if retry == "restart":
        return NEW, 0, "retry=restart: starts again from step 0" if stored is not None else ""
    if directory.checkpoint_path.exists():
        return RESUME, checkpoint.peek_step(directory.checkpoint_path), ""
    if stored is not None:
        return NEW, 0, f"restarts: the last attempt ended {stored.get('status')} without a checkpoint"
    return NEW, 0, ""


@lru_cache(maxsize=8)
def measured_rates(run_root: Path) -> dict[tuple[str, str, int], Rate]:
    """Median env steps/s of the completed runs under run_root, per (algorithm, task, actor count)."""
    found: dict[tuple[str, str, int], list[tuple[float, int]]] = {}
    for path in run_root.rglob(RESULT) if run_root.is_dir() else ():
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if result.get("status") == "completed" and result.get("env_steps_per_s"):
            key = (result["algo"], result["env"], int(result["n_actors"]))
            found.setdefault(key, []).append((float(result["env_steps_per_s"]), int(result.get("torch_threads") or 1)))
    rates = {}
    for key, runs in found.items():
        threads = Counter(t for _, t in runs).most_common(1)[0][0]
        rates[key] = Rate(statistics.median(r for r, _ in runs), threads,
                          f"measured: median of {plural(len(runs), 'completed run')} under {run_root}")
    return rates


def plan_job(overrides: list[str], cfg: DictConfig) -> JobPlan:
    """The plan of one composed job (cfg includes its hydra node)."""
    config = task_config(cfg)
    n_actors = actor_count(config.n_actors, config.algo.default_actors)
    directory, identity = RunDirectory(job_dir(cfg)), identity_of(config, n_actors)
    old = migrate.find_old(directory, config, identity)
    state, step, detail = job_state(old or directory, identity, config.retry)
    if old is not None:
        detail = "; ".join(filter(None, [f"now at {old.path}, which the launch moves here", detail]))
    rate = None
    if state in (NEW, RESUME):
        root = Path(config.run_root).absolute()
        rate = measured_rates(root).get((config.algo.name, config.env.name, n_actors)) or \
            reference_rate(config.algo.name, n_actors, config.threads)
    return JobPlan(tuple(overrides), directory.path, state, step, config.budget.total_steps, rate, detail)


def launcher_parallelism(hydra_cfg: DictConfig, jobs: int) -> tuple[str, int]:
    """The launcher's name and how many jobs it runs at once."""
    target = str(OmegaConf.select(hydra_cfg, "launcher._target_") or "")
    launcher = OmegaConf.select(hydra_cfg, "launcher")
    if "joblib" in target:
        n = int(launcher.n_jobs)
        return "joblib", cpu_count() if n <= 0 else n
    if "submitit" in target and "Slurm" in target:
        return "submitit (SLURM)", int(launcher.array_parallelism)
    if "submitit" in target:
        return "submitit (local)", int(OmegaConf.select(hydra_cfg, "sweeper.max_batch_size") or jobs)
    return "basic", 1


def _hours(value: float | None) -> str:
    if value is None:
        return "?"
    return f"{value:,.0f}" if value >= 1000 else f"{value:.3g}"


def format_plan(plans: list[JobPlan], launcher: str, parallel: int) -> str:
    """One line per job, then totals per state and the launcher's wall-clock estimate."""
    sources: dict[str, int] = {}
    lines = [f"dry run: {plural(len(plans), 'job')}; nothing was run and no directory was created"]
    for plan in plans:
        tag = ""
        if plan.rate is not None:
            tag = f"[{sources.setdefault(plan.rate.source, len(sources) + 1)}]"
        elif plan.runs:
            tag = "[no rate known]"
        detail = f"  ({plan.detail})" if plan.detail else ""
        cost = _hours(plan.cpu_hours) if plan.runs else "-"
        lines.append(f"  {plan.state_text:<24} {cost:>8} CPU-h {tag:<5} {plan.run_dir}  "
                     f"{' '.join(plan.overrides)}{detail}")
    lines.append(f"estimates from (reference = {REFERENCE_SOURCE}, rdr/rates.py):")
    lines += [f"  [{number}] {source}" for source, number in sources.items()]
    lines.append("totals:")
    for state in (NEW, RESUME, COMPLETED, DIVERGED, CONFLICT, BUSY):
        group = [p for p in plans if p.state == state]
        if group:
            cpu = [p.cpu_hours for p in group]
            cost = f", {_hours(sum(cpu) if None not in cpu else None)} CPU-h" if state in (NEW, RESUME) else ""
            refused = ", would be refused" if state in (CONFLICT, BUSY) else ""
            lines.append(f"  {state}: {plural(len(group), 'job')}{cost}{refused}")
    running = [p for p in plans if p.runs]
    hours = [p.hours for p in running]
    if None in hours:
        wall = "unknown (a job has no rate)"
    elif not running:
        wall = "0 h: nothing to run"
    else:  # jobs run `parallel` at a time; no schedule beats the longest job or the total spread evenly
        wall = f"about {max(max(hours), sum(hours) / min(parallel, len(running))):.3g} h wall-clock"
    lines.append(f"launcher {launcher}, {plural(parallel, 'job')} at a time: {len(running)} to run, {wall}")
    return "\n".join(lines)
