"""One study: what it searches and runs (Plan), its Optuna storage under the run root, the objective, and the
workers that run trials against the shared storage.

Every run of a trial is composed from conf/ with Hydra's compose API, exactly as `python launch.py OVERRIDES`
would compose it, and trained by `rdr.run.lifecycle.run` in the directory launch.py would use: the study's runs are
ordinary run directories under RUN_ROOT/STUDY/, which the analysis reads like any sweep.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import optuna
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState

import rdr.commands.hydra_config
from rdr.run import lifecycle
from rdr.run.outcomes import StopRun
from rdr.setup.validation import ConfigError, task_config, validate
from rdr.storage.run_record import Status
from rdr.tune.score import normalised_return
from rdr.tune.space import Param, SpecError

CONF = Path(__file__).resolve().parents[2] / "conf"
STORAGE_FILE = "study.db"
PLAN_ATTR = "rdr_plan"  # the study's user attribute holding what it searches and runs (checked on resume)
RUNS_ATTR = "run_dirs"  # each trial's user attribute: its run directories, in the order they ran


class StudyMismatch(ValueError):
    """The stored study was started with another search space, overrides, tasks or seeds."""


@dataclass(frozen=True)
class Plan:
    """What the study searches (space), the fixed overrides of every run, and the tasks x seeds each trial runs."""

    study: str
    space: tuple[Param, ...]
    overrides: tuple[str, ...]
    envs: tuple[str, ...]  # env config names; () = the config's env
    seeds: tuple[int, ...]  # () = the config's seed
    references: dict[str, tuple[float, float]] | None  # None: score = raw final return (one task)
    threads_per_run: int | None = None  # None: the config's `threads`
    root: Path = field(default=Path("runs"), compare=False)  # RUN_ROOT/STUDY, holds the storage and the runs

    def identity(self) -> dict:
        """The part of the plan a resumed study must share with the stored one."""
        keep = ("space", "overrides", "envs", "seeds", "references")
        plan = asdict(self)
        return {k: _plain(plan[k]) for k in keep}

    def run_overrides(self, values: dict[str, str]) -> list[list[str]]:
        """The Hydra overrides of each run of a trial with these searched values: tasks outer, seeds inner."""
        base = [*self.overrides, *(f"{k}={v}" for k, v in values.items()), f"sweep={self.study}"]
        if self.threads_per_run is not None:
            base.append(f"threads={self.threads_per_run}")
        envs = [[f"env={e}"] for e in self.envs] or [[]]
        seeds = [[f"seed={s}"] for s in self.seeds] or [[]]
        return [base + e + s for e in envs for s in seeds]

    def score(self, env: str, final_return: float) -> float:
        return final_return if self.references is None else normalised_return(final_return, self.references[env])


def _plain(value: object) -> object:
    """JSON-compatible form (tuples as lists), so a plan read back from storage compares equal."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def compose_run(overrides: Sequence[str]) -> tuple[DictConfig, Path]:
    """The config launch.py would run with these overrides, and the run directory it would use
    (conf/config.yaml's hydra.run.dir; compose fills hydra.job.override_dirname as a launch does)."""
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides), return_hydra_config=True)
    task_config(cfg)  # a key or value the run path is made of fails here, named, not as the path's
    run_dir = Path(OmegaConf.select(cfg, "hydra.run.dir"))
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg, run_dir


def check_runs(plan: Plan) -> None:
    """Compose and validate a run for every task and every edge of the search space, before any compute:
    an unknown key, a wrong type or a value the schema refuses fails here (ConfigError, Hydra's errors)."""
    for param in plan.space:
        for value in param.extremes():
            for overrides in plan.run_overrides({param.key: value}):
                try:
                    validate(lifecycle.to_config(compose_run(overrides)[0]))
                except (ConfigError, HydraException, OmegaConfBaseException) as err:
                    raise SpecError(f"{param.key}={value} (an edge of the search space) cannot run: {err}") from None


# ----- the storage --------------------------------------------------------------------------------------
def storage_url(root: Path) -> str:
    return f"sqlite:///{(root / STORAGE_FILE).resolve()}"


def open_storage(root: Path, heartbeat_s: int) -> RDBStorage:
    """The study's SQLite storage. A trial whose process died stops sending heartbeats; after 2 heartbeats
    without one it is marked FAIL and re-enqueued with the same values (RetryHeartbeatStaleTrialCallback), so its
    retry reuses the run directory and resumes it from its last checkpoint."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # heartbeats: stable since 2.9
        return RDBStorage(storage_url(root), heartbeat_interval=heartbeat_s, grace_period=2 * heartbeat_s,
                          heartbeat_stale_trial_callback=retry(),
                          engine_kwargs={"connect_args": {"timeout": 120}})  # workers wait for SQLite's write lock


def retry() -> RetryHeartbeatStaleTrialCallback:
    """Re-enqueues a failed trial with its values and its reported evaluations."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # stable since Optuna 2.8
        return RetryHeartbeatStaleTrialCallback(inherit_intermediate_values=True)


@dataclass(frozen=True)
class Engine:
    """How trials are proposed, pruned and watched: the options of python -m rdr.tune besides the plan."""

    sampler: str = "tpe"  # tpe | random
    seed: int = 0
    startup_trials: int = 10  # TPE: random trials before it models the results
    pruner: str = "median"  # median | halving | none
    prune_after: int = 3  # median: finished trials before it prunes
    warmup_steps: int = 0  # median: steps before a trial may be pruned; halving: its minimum resource
    heartbeat_s: int = 60

    def make_sampler(self, worker: int, existing: int) -> optuna.samplers.BaseSampler:
        """Seeded per worker and shifted by the trials the study already holds, so that neither parallel workers
        nor a resumed study propose the values of earlier trials again."""
        seed = self.seed + 1000 * worker + existing
        if self.sampler == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=self.startup_trials)

    def make_pruner(self) -> optuna.pruners.BasePruner:
        if self.pruner == "median":
            return optuna.pruners.MedianPruner(n_startup_trials=self.prune_after, n_warmup_steps=self.warmup_steps)
        if self.pruner == "halving":
            return optuna.pruners.SuccessiveHalvingPruner(min_resource=max(self.warmup_steps, 1))
        return optuna.pruners.NopPruner()

    def open(self, plan: Plan, worker: int = 0, existing: int = 0) -> optuna.Study:
        return load_study(plan, open_storage(plan.root, self.heartbeat_s), self.make_sampler(worker, existing),
                          self.make_pruner())


def load_study(plan: Plan, storage: RDBStorage, sampler: optuna.samplers.BaseSampler,
               pruner: optuna.pruners.BasePruner) -> optuna.Study:
    """Create the study, or load the stored one after checking that it is the same study."""
    study = optuna.create_study(study_name=plan.study, storage=storage, sampler=sampler, pruner=pruner,
                                direction="maximize", load_if_exists=True)
    stored, wanted = study.user_attrs.get(PLAN_ATTR), plan.identity()
    if stored is None:
        study.set_user_attr(PLAN_ATTR, wanted)
    elif stored != wanted:
        diff = [f"{k}: stored {stored.get(k)!r}, requested {wanted[k]!r}" for k in wanted if stored.get(k) != wanted[k]]
        raise StudyMismatch(f"study {plan.study!r} in {plan.root} was started with another plan; nothing was run.\n  "
                            + "\n  ".join(diff) + "\nName a new study (--study NAME) or repeat the original command.")
    return study


def counted_trials(study: optuna.Study) -> int:
    """Trials that count toward --trials: finished ones, except failures that were retried (killed trials)."""
    trials = study.get_trials(deepcopy=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retried = {RetryHeartbeatStaleTrialCallback.retried_trial_number(t) for t in trials} - {None}
    finished = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
    return sum(t.state in finished and t.number not in retried for t in trials)


# ----- the objective -----------------------------------------------------------------------------------
class PruningSink:
    """A RowSink: reports each evaluation's score to the trial and stops the run when the pruner says so.

    Steps are counted across the trial's runs (run j's step s is reported at j * total_steps + s), so trials are
    compared at the same run and step. A run's last evaluation is only reported: the objective asks the pruner
    between runs, so a run that reached its budget is recorded as completed."""

    def __init__(self, trial: optuna.Trial, offset: int, total_steps: int, score) -> None:
        self.trial, self.offset, self.total_steps, self.score = trial, offset, total_steps, score

    def __call__(self, kind: str, row: dict[str, float]) -> None:
        if kind != "eval":
            return
        step = int(row["step"])
        self.trial.report(self.score(row["return_mean"]), self.offset + step)
        if step < self.total_steps and self.trial.should_prune():
            raise StopRun(Status.PRUNED,
                                    f"pruned at step {step}: below the pruner's threshold of the other trials")


def objective(plan: Plan, trial: optuna.Trial) -> float:
    """Mean score over the trial's runs (tasks x seeds), each a normal run directory."""
    values = {p.key: p.suggest(trial) for p in plan.space}
    runs = [compose_run(overrides) for overrides in plan.run_overrides(values)]
    trial.set_user_attr(RUNS_ATTR, [str(run_dir) for _, run_dir in runs])
    scores, offset = [], 0
    for cfg, run_dir in runs:
        total = int(cfg.budget.total_steps)
        sink = PruningSink(trial, offset, total, lambda ret, env=cfg.env.name: plan.score(env, ret))
        try:
            final = lifecycle.run(cfg, run_dir, sinks=[sink])
        except StopRun as stop:
            raise optuna.TrialPruned(str(stop)) from None
        scores.append(plan.score(cfg.env.name, final))
        offset += total
        if len(scores) < len(runs):
            trial.report(float(np.mean(scores)), offset)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned after {len(scores)} of {len(runs)} runs")
    score = float(np.mean(scores))
    if not math.isfinite(score):
        raise ValueError(f"the trial's score is {score} (final returns {scores})")
    return score


def work(plan: Plan, engine: Engine, worker: int, existing: int, n_trials: int) -> None:
    """Run n_trials trials of the study in this process (a joblib worker, or the main process)."""
    rdr.commands.hydra_config.register()
    study = engine.open(plan, worker, existing)
    current: list[int] = []

    def tracked(trial: optuna.Trial) -> float:
        current[:] = [trial.number]
        return objective(plan, trial)

    try:
        study.optimize(tracked, n_trials=n_trials, catch=(Exception,), gc_after_trial=False)
    except (KeyboardInterrupt, SystemExit):
        # Ctrl-C: Optuna marked the trial FAIL; enqueue it again, like a killed trial, so that the next invocation
        # resumes its run. (A trial left RUNNING is retried through its stopped heartbeat.)
        interrupted = [t for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)) if t.number in current]
        for trial in interrupted:
            retry()(study, trial)
        raise


def shares(total: int, workers: int) -> list[int]:
    """total trials split as evenly as possible over the workers, largest shares first."""
    sizes = [total // workers + (i < total % workers) for i in range(workers)]
    return [n for n in sizes if n]
