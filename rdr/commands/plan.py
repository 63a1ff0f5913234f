"""A sweep's dry run: what each job would do and what it would cost, without running or creating anything.

The sweeper (hydra_plugins/rdr_sweeper) composes every job as for a real sweep and hands the configs
here. For each job: its run directory (Hydra's hydra.sweep.dir/subdir), its state (new, resume from
step N, completed, conflicting config, or running now in another process) and its estimated CPU-hours,
priced from the completed runs of the same algorithm, task, actor count and torch threads under the same
run root (their env steps over their training time, rdr/storage/attempts.py), else from the reference machine's
table (rdr/config/rates.py); each line says which.
"""

from __future__ import annotations

import fcntl
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from rdr.config.identity import RunDirectoryConflict, identity_of
from rdr.config.rates import PROCESS_START_S, SLURM_START_S, Rate, reference_rate
from rdr.config.schema import Config, actor_count, cpu_count
from rdr.messages.wording import plural
from rdr.run.rerun import skip_reason
from rdr.setup.validation import resolve_device, task_config
from rdr.storage import attempts, checkpoint, migrate
from rdr.storage.records import RESULT, RunDirectory, read_record, run_dirs_under
from rdr.storage.run_record import RunRecord, Status

NEW, RESUME, COMPLETED, DIVERGED, CONFLICT, BUSY, REJECTED = (
    "new", "resume", "completed", "diverged (skipped)", "conflicting config", "running now", "checkpoint rejected")
SKIPPED = (COMPLETED, DIVERGED)  # what a real sweep does not launch: rdr.run.lifecycle.run would only skip them


@dataclass(frozen=True)
class JobPlan:
    overrides: tuple[str, ...]
    run_dir: Path
    state: str
    step: int  # the step the job starts from
    total_steps: int
    rate: Rate | None  # None: completed, refused, or no rate known
    detail: str = ""
    seed: int | None = None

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


def shared_directories(jobs: Sequence[Sequence[str]], run_dirs: Sequence[Path]) -> list[str]:
    """For each run directory that two or more jobs of one sweep would train in (they differ only in runtime keys,
    which the directory leaves out), a line naming it and the jobs: launched in parallel the second one would be
    refused as busy, one after the other it would be skipped as completed with the other's settings."""
    by_dir: dict[Path, list[str]] = {}
    for job, run_dir in zip(jobs, run_dirs):
        by_dir.setdefault(run_dir, []).append(" ".join(job))
    return [f"  {path}\n" + "".join(f"    {job}\n" for job in shared) for path, shared in by_dir.items()
            if len(shared) > 1]


def is_busy(path: Path) -> bool:
    """Whether another process holds the run's lock now (RunDirectory.lock); creates nothing."""
    lock = path / ".lock"
    if not lock.exists():
        return False
    with open(lock, "rb") as handle:  # read-only: a run directory on read-only storage can be asked too
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
    return False


def job_state(directory: RunDirectory, identity: dict, retry: str | None = None) -> tuple[str, int, str]:
    """(state, the step a run would start from, a detail), as rdr.run.lifecycle.run would decide them (its
    skip_reason for completed and diverged runs, and `retry`)."""
    try:
        stored = directory.check_identity(identity)
    except RunDirectoryConflict as err:
        return CONFLICT, 0, f"{plural(len(err.differing), 'differing key')}: " + "; ".join(err.differing)
    if is_busy(directory.path):
        return BUSY, 0, "another process trains in it; this job would be refused"
    if skip_reason(stored, retry):
        state = COMPLETED if stored.status == Status.COMPLETED else DIVERGED
        detail = "" if state == COMPLETED else "rerun with retry=diverged or retry=restart to train it"
        return state, int(stored.steps or 0), detail
    if retry == "restart":
        return NEW, 0, "retry=restart: starts again from step 0" if stored is not None else ""
    if directory.checkpoint_path.exists() or directory.previous_checkpoint_path.exists():
        usable, rejected = checkpoint.first_usable(directory, identity)
        if usable is None:
            return REJECTED, 0, f"{rejected[0]}; rerun with retry=restart to start again from step 0"
        fallback = f"{rejected[0]}: falls back to {usable.path.name}" if rejected else ""
        return RESUME, usable.step, fallback
    if stored is not None:
        return NEW, 0, f"restarts: the last attempt ended {stored.status} without a checkpoint"
    return NEW, 0, ""


@lru_cache(maxsize=8)
def measured_rates(run_root: Path) -> dict[tuple[str, str, int, int], Rate]:
    """Median env steps/s of the completed runs under run_root, per (algorithm, task, actor count, torch threads):
    each run's env steps over its training wall time, per thread count its attempts used (rdr/storage/attempts.py; a
    record written before attempts were kept reads as one)."""
    found: dict[tuple[str, str, int, int], list[float]] = {}
    for path in (folder / RESULT for folder in run_dirs_under([run_root])):
        try:
            result = read_record(path)
            if result.status != Status.COMPLETED:
                continue
            for threads, rate in rates_by_threads(result).items():
                found.setdefault((result.algo, result.env, int(result.n_actors), threads), []).append(rate)
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return {key: Rate(statistics.median(runs), key[3], f"measured: median of {plural(len(runs), 'completed run')} "
                      f"of {key[0]} on {key[1]} with {plural(key[3], 'thread')} under {run_root}")
            for key, runs in found.items()}


def rates_by_threads(result: RunRecord) -> dict[int, float]:
    """{torch threads: env steps/s} of one completed run: per thread count, the steps its attempts ran over
    their wall time (a record written before attempts were kept: its one attempt, rdr.storage.run_record.migrated)."""
    steps: dict[int, float] = {}
    walls: dict[int, float] = {}
    for a in result.attempts or ():
        if not a.wall_time_s:
            continue
        threads = attempts.threads_of(result, a)
        steps[threads] = steps.get(threads, 0) + a.steps - (a.start_step or 0)
        walls[threads] = walls.get(threads, 0) + a.wall_time_s
    return {t: steps[t] / walls[t] for t in steps if steps[t] > 0}


def plan_job(overrides: list[str], cfg: DictConfig, priced: bool = True) -> JobPlan:
    """The plan of one composed job (cfg includes its hydra node); `priced=False` skips the cost estimate (a
    real sweep needs only the state)."""
    return plan_checked(overrides, task_config(cfg), job_dir(cfg), priced)


def plan_checked(overrides: list[str], config: Config, run_dir: Path, priced: bool = True) -> JobPlan:
    """plan_job of a job whose typed config and run directory the caller has (the sweeper, which checked them)."""
    n_actors = actor_count(config.n_actors, config.algo.default_actors)
    directory = RunDirectory(run_dir)
    device_type = resolve_device(config.device, here=False).type  # part of the identity, as run() decides it
    identity = identity_of(config, n_actors, device_type)
    old = migrate.find_old(directory, config, identity)
    state, step, detail = job_state(old or directory, identity, config.retry)
    if old is not None:  # a launch moves it here (rdr.storage.migrate); a sweep launches no finished run
        where = "which stays there (a sweep launches no finished run)" if state in SKIPPED else \
            "which the launch moves here"
        detail = "; ".join(filter(None, [f"now at {old.path} (the layout without the budget), {where}", detail]))
    rate = None
    if priced and state in (NEW, RESUME):
        root = Path(config.run_root).absolute()
        threads = config.threads or cpu_count()  # null: torch's default, one thread per core it may use
        rate = measured_rates(root).get((config.algo.name, config.env.name, n_actors, threads)) or \
            reference_rate(config.algo.name, n_actors, threads, config.env.id)
    return JobPlan(tuple(overrides), directory.path, state, step, config.budget.total_steps, rate, detail, config.seed)


def launcher_parallelism(hydra_cfg: DictConfig, jobs: int) -> tuple[str, int, float]:
    """The launcher's name (with where its count comes from, on SLURM), how many jobs it runs at once, and the
    seconds each job costs outside its training loop (rdr/config/rates.py: 0 where jobs share a process)."""
    target = str(OmegaConf.select(hydra_cfg, "launcher._target_") or "")
    launcher = OmegaConf.select(hydra_cfg, "launcher")
    if "joblib" in target:  # loky's workers are reused: each imports once, not once per job
        n = int(launcher.n_jobs)
        return "joblib", cpu_count() if n <= 0 else n, 0.0
    if "Slurm" in target:  # the array's limit, and what the cluster grants, which only the user knows
        array, cluster = int(launcher.array_parallelism), OmegaConf.select(launcher, "cluster_parallelism")
        if cluster is None:
            return (f"SLURM (array_parallelism {array}; hydra.launcher.cluster_parallelism, the jobs your cluster "
                    "runs for you at once, is not set)"), array, SLURM_START_S
        return f"SLURM (the smaller of array_parallelism {array} and cluster_parallelism {cluster})", \
            min(array, int(cluster)), SLURM_START_S
    if "submitit" in target:
        return "submitit (local)", int(OmegaConf.select(hydra_cfg, "sweeper.max_batch_size") or jobs), PROCESS_START_S
    return "basic", 1, 0.0
