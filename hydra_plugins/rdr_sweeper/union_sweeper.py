"""A Hydra sweeper that launches the union of several Cartesian grids.

Hydra's BasicSweeper sweeps one Cartesian product. The paper's Tables I and II need a union: the
multi-actor methods at beta 0 and 0.001, but TD3 and SAC (one actor, no RDR) at beta 0 only. Select it
with `override /hydra/sweeper: union` and list the grids:

    hydra:
      sweeper:
        params: {env: "hopper,walker2d", seed: "range(5)"}   # shared by every grid
        grids:
          - {algo: "darc,cal", beta: "0,0.001"}
          - {algo: "td3,sac", beta: "0"}

Each grid is swept as BasicSweeper sweeps `params`: params, then the grid, then the command line (a key
given later replaces it). Jobs that two grids share run once. With no grids it is the BasicSweeper.

Before the first job starts, every job's config is composed and checked by rdr.setup.validation, so a bad value
anywhere in a sweep (a negative beta, TD3 with RDR, an actor count an algorithm cannot take) is refused
before any compute, with the job's overrides in the message. This is the platform's default sweeper.

`hydra.sweeper.dry_run=true` stops after that check: it prints each job's run directory, state and
estimated cost (rdr/commands/plan.py; a big sweep by cell, each job with `hydra.sweeper.list_jobs=true`:
rdr/commands/plan_text.py) and runs nothing, creating no directory. Each config shape (the choice of config groups) is
composed once (job_configs.py), so checking Table I's 280 jobs takes seconds. A real sweep hands the launcher only
the jobs that would train: completed runs (and diverged ones, unless `retry` is given) are decided by the
dry run's own rdr.commands.plan.job_state, counted as skipped and never submitted, so a rerun of a finished sweep
on SLURM queues nothing.
Hydra only instantiates plugins from the hydra_plugins package, which is why this lives here.
"""

# No `from __future__ import annotations`: Hydra's plugin scanner runs this module before it is in
# sys.modules, where dataclasses would look string annotations up.
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf


@dataclass
class UnionSweeperConf:
    _target_: str = "hydra_plugins.rdr_sweeper.union_sweeper.UnionSweeper"
    max_batch_size: Optional[int] = None  # noqa: UP045 (OmegaConf 2.3 reads typing.Optional)
    params: Optional[dict[str, str]] = None  # noqa: UP045
    grids: list[dict[str, Any]] = field(default_factory=list)  # values: sweep strings or scalars
    dry_run: bool = False  # print what each job would do and cost; run nothing
    list_jobs: bool = False  # a dry run of a big sweep shows a line per cell; this, a line per job


ConfigStore.instance().store(group="hydra/sweeper", name="union", node=UnionSweeperConf, provider="rdr")


class UnionSweeper(BasicSweeper):
    def __init__(self, max_batch_size: Optional[int], params: Any = None, grids: Any = None,  # noqa: UP045
                 dry_run: bool = False, list_jobs: bool = False) -> None:
        super().__init__(max_batch_size=max_batch_size, params=params)
        self.grids = [dict(grid) for grid in grids or []] or [{}]
        self.dry_run, self.list_jobs = dry_run, list_jobs
        self._jobs: list[list[str]] = []

    def expand(self, arguments: list[str]) -> list[list[str]]:
        """The override lists of every job, in grid order, without repeats."""
        from rdr.config.sweep_grids import union_jobs

        return union_jobs(self.params, self.grids, arguments, self.hydra_context.config_loader)

    def sweep(self, arguments: list[str]):
        from rdr.commands import plan, plan_text, sweep_progress
        from rdr.run.outcomes import StorageFailed
        from rdr.setup.validation import check_resolves

        self._jobs = self.expand(arguments)
        check_resolves(self.config, "hydra.sweep.dir")
        plans = self.check_and_plan(self._jobs)
        if self.dry_run:
            print(plan_text.format_plan(plans, *plan.launcher_parallelism(self.config.hydra, len(plans)),
                                        every_job=self.list_jobs))
            return []
        sweep_dir = Path(self.config.hydra.sweep.dir)
        done = [p for p in plans if p.state in plan.SKIPPED]
        try:
            sweep_progress.start(sweep_dir, len(self._jobs))  # the count of its progress lines
            if done:
                sweep_progress.record_skipped(sweep_dir, done)
        except OSError as err:  # a full disk, a read-only sweep folder: before any job, and without a traceback
            raise StorageFailed(f"{err}\nnothing was launched and no run was changed. Free space (or make {sweep_dir} "
                                "writable) and rerun the same command.") from None
        self._jobs = [job for job, p in zip(self._jobs, plans) if p.state not in plan.SKIPPED]
        try:
            return super().sweep(arguments)  # BasicSweeper creates the sweep directory here
        except BaseException:
            sweep_progress.print_closing_count(sweep_dir)  # Hydra skips on_multirun_end, which prints it otherwise
            raise

    def check_and_plan(self, jobs: list[list[str]]) -> list:
        """What each job would do (rdr.commands.plan.plan_job), as the dry run prints it and the real sweep filters on,
        after checking every job's composed config; raises naming every invalid job."""
        from hydra_plugins.rdr_sweeper.job_configs import JobConfigs
        from rdr.commands.plan import plan_checked, shared_directories
        from rdr.setup.validation import ConfigError, validate  # the training side owns what is valid

        problems, plans = [], []
        # SLURM jobs train on the cluster's nodes: a GPU there is checked by the job, not on this (login) node
        device_here = "Slurm" not in str(OmegaConf.select(self.config, "hydra.launcher._target_") or "")
        configs = JobConfigs(self.hydra_context.config_loader, self.config)
        for job in jobs:
            cfg = configs.compose(job)
            with job_hydra_config(cfg):
                try:
                    run_dir, config = run_dir_and_config(cfg)
                    validate(config, device_here)
                except ConfigError as err:
                    problems.append(f"  {' '.join(job)}\n    {err}")
                    continue
                if not problems:  # a sweep with an invalid job is refused: no plan is needed
                    plans.append(plan_checked(job, config, run_dir, priced=self.dry_run))
        if problems:
            raise ConfigError(f"{len(problems)} of {len(jobs)} jobs of this sweep are invalid; nothing was run:\n"
                              + "\n".join(problems))
        shared = shared_directories(jobs, [p.run_dir for p in plans])
        if shared:
            raise ConfigError("jobs of this sweep differ only in runtime keys (threads, device, logger, ...), so they "
                              "would train in one run directory; nothing was run:\n" + "".join(shared)
                              + "Sweep a runtime key in separate launches, or drop it from the sweep.")
        return plans

    def split_arguments(self, overrides, max_batch_size):  # called by BasicSweeper.sweep in place of its own
        return list(self.split_overrides_to_chunks(self._jobs, max_batch_size)) if self._jobs else []


def run_dir_and_config(cfg: DictConfig) -> tuple[Path, Any]:
    """A job's run directory and typed config (rdr.setup.validation.task_config), which takes the hydra node from cfg,
    this job's own copy, instead of copying it: so the directory, which the hydra node names, is read first. A value the
    directory needs that does not resolve is refused as task_config words it."""
    from omegaconf.errors import OmegaConfBaseException

    from rdr.commands.plan import job_dir
    from rdr.setup.validation import task_config

    try:
        run_dir = job_dir(cfg)
    except OmegaConfBaseException:
        task_config(cfg)  # raises the ConfigError that names the value
        raise
    return run_dir, task_config(cfg, own=True)


@contextmanager
def job_hydra_config(cfg: DictConfig) -> Iterator[None]:
    """HydraConfig set to one job's config while it is checked or planned, as Hydra sets it when the job runs,
    so keys that read the hydra node resolve as they will in the job (launcher=slurm's
    `threads: ${hydra:launcher.cpus_per_task}`); the launching process's own HydraConfig is restored after."""
    instance = HydraConfig.instance()
    previous = instance.cfg
    instance.set_config(cfg)
    try:
        yield
    finally:
        instance.cfg = previous
