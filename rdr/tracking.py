"""Tracking backends: TensorBoard, Weights & Biases and MLflow as sinks of the rows the loop logs.

The CSV files stay the source of truth (atomic, trimmed on resume, what `analysis` reads); a backend gets
each row of train.csv and eval.csv after it is written there, with the env step as its x axis, under
`train/<column>` and `eval/<column>`. Each backend's library is imported only when it is selected, and
`problems(cfg)` names a missing extra or an unwritable tracking directory before anything runs. A backend
that fails mid-run logs one warning and is dropped; the run goes on and the CSV files stay complete.

One tracker run per run directory, found again when the run resumes or is requeued:
  tensorboard  event files in the run directory; on resume `purge_step` hides the points logged after the
               checkpoint, so the curves have no duplicated or orphaned points.
  wandb        the run id is a hash of the run directory, with resume="allow"; finish() at the end of every
               job, so launcher workers that run several jobs never mix two runs.
  mlflow       a run tagged rdr.run_dir=<run directory> in the experiment named after the sweep; on resume it
               is reopened and only rows past its last logged step are added. params = the resolved config.
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import importlib.util
import logging
import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from omegaconf import OmegaConf

from rdr.config import Config, MlflowConfig, TensorBoardConfig, WandbConfig
from rdr.identity import flatten

log = logging.getLogger(__name__)

# The module each backend needs and the extra that installs it.
REQUIRES = {"tensorboard": ("tensorboard", "tensorboard"), "wandb": ("wandb", "wandb"), "mlflow": ("mlflow", "mlflow")}
WANDB_MODES = ("offline", "online", "disabled")
MLFLOW_DB = "mlflow.db"  # the default store, under the run root: MLflow 3 refuses its old file store by default


@dataclass(frozen=True)
class TrackedRun:
    """What a backend needs to know about the run it tracks."""

    path: Path  # the run directory
    name: str  # its path below the sweep directory, e.g. darc/nav2d_v1/beta0.001-n2/seed0
    group: str  # the name without its last segment (the seed): the run's cell
    sweep: str
    run_root: Path
    resume_step: int  # the checkpoint's step; 0 for a fresh start
    config: dict[str, Any]  # the resolved config


class Backend(Protocol):
    def log(self, kind: str, row: dict[str, float]) -> None: ...

    def summary(self, values: dict[str, float]) -> None: ...

    def close(self, status: str) -> None: ...  # status: completed, failed or interrupted


def selected(cfg: Config) -> list[str]:
    """The backends besides the CSV files that the `logger` group selects."""
    return [name for name in REQUIRES if getattr(cfg.logger, name) is not None]


def problems(cfg: Config) -> list[str]:
    """Why the selected backends cannot run (a missing extra, a bad option, an unwritable directory)."""
    found = []
    for name in selected(cfg):
        module, extra = REQUIRES[name]
        if importlib.util.find_spec(module) is None:
            found.append(f"logger={name} needs the {module} package: pip install -e \".[{extra}]\"")
    if cfg.logger.wandb is not None:
        options = cfg.logger.wandb
        if options.mode not in WANDB_MODES:
            found.append(f"logger.wandb.mode={options.mode!r}: use one of {', '.join(WANDB_MODES)}")
        if options.dir is not None:
            found += _unwritable("logger.wandb.dir", Path(options.dir))
    if cfg.logger.mlflow is not None:
        db = sqlite_path(mlflow_uri(cfg.logger.mlflow, Path(cfg.run_root)))
        if db is not None:
            found += _unwritable("logger.mlflow.tracking_uri", db.parent)
    return found


def _unwritable(key: str, directory: Path) -> list[str]:
    """A problem if `directory` cannot be created or written: its nearest existing ancestor decides."""
    existing = directory.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        return [f"{key}: {directory} cannot be created, {existing} is not a directory"]
    if not os.access(existing, os.W_OK | os.X_OK):
        return [f"{key}: {directory} is not writable ({existing} is read-only for this user)"]
    return []


def mlflow_uri(options: MlflowConfig, run_root: Path) -> str:
    return options.tracking_uri or f"sqlite:///{(run_root / MLFLOW_DB).absolute()}"


def sqlite_path(uri: str) -> Path | None:
    """The database file of a sqlite:/// URI (None for any other store)."""
    prefix = "sqlite:///"
    return Path(uri[len(prefix):]) if uri.startswith(prefix) else None


def tracked_run(cfg: Config, run_dir: Path, resume_step: int) -> TrackedRun:
    sweep_dir = Path(cfg.run_root) / cfg.sweep
    try:
        name = run_dir.absolute().relative_to(sweep_dir.absolute()).as_posix()
    except ValueError:  # a run directory chosen by hand, outside the sweep's
        name = run_dir.name
    group = name.rpartition("/")[0] or name
    config = OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)
    return TrackedRun(run_dir, name, group, cfg.sweep, Path(cfg.run_root), resume_step, config)


def mlflow_params(config: dict[str, Any]) -> dict[str, str]:
    """{"algo": {"hidden": [8]}} -> {"algo.hidden": "[8]"}: MLflow params are flat strings. An empty mapping
    (env.kwargs: {}) gives no param, as no key lies below it."""
    return {key: str(value) for key, value in flatten(config).items() if value != {}}


# ----- the backends -----------------------------------------------------------------------------------
class TensorBoard:
    def __init__(self, options: TensorBoardConfig, run: TrackedRun) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.last_step = run.config["budget"]["total_steps"]

        # purge_step: TensorBoard hides every point at or past it that earlier event files hold, which are
        # the rows logged after the checkpoint (train.csv and eval.csv drop the same rows).
        self.writer = SummaryWriter(log_dir=str(run.path), purge_step=run.resume_step + 1)

    def log(self, kind: str, row: dict[str, float]) -> None:
        step = int(row["step"])
        for key, value in row.items():
            if key != "step":
                self.writer.add_scalar(f"{kind}/{key}", value, global_step=step)
        # On disk now, not at the writer's next timed flush: a hard kill must not lose rows from before the
        # checkpoint, which the resumed attempt does not log again. Rows come every log_every updates: cheap.
        self.writer.flush()

    def summary(self, values: dict[str, float]) -> None:
        for key, value in values.items():
            self.writer.add_scalar(key, value, global_step=self.last_step)

    def close(self, status: str) -> None:
        self.writer.close()


def wandb_id(run_dir: Path) -> str:
    """A W&B run id that every attempt of the run directory gets: a hash of its absolute path."""
    return hashlib.sha256(str(run_dir.resolve()).encode()).hexdigest()[:24]


WANDB_SAVED = ".wandb_saved_through"  # in the run directory: the last step a finished W&B attempt holds


class Wandb:
    """W&B writes an attempt's rows to disk (offline) or the server (online) when the run finishes: a hard kill
    (SIGKILL, the OOM killer) loses them. So every clean finish notes the last step it logged, and the next
    attempt first logs again the CSV rows from past that step to its checkpoint."""

    def __init__(self, options: WandbConfig, run: TrackedRun) -> None:
        import wandb

        settings = wandb.Settings(console="off", quiet=True)  # the loop's progress bar keeps the terminal
        self.run = wandb.init(
            project=options.project or run.sweep, entity=options.entity, group=options.group or run.group,
            name=run.name, id=wandb_id(run.path), resume="allow", mode=options.mode,
            dir=str(options.dir or run.path), config=run.config, reinit="create_new", settings=settings)
        self.run.define_metric("env_step")
        for kind in ("train", "eval"):
            self.run.define_metric(f"{kind}/*", step_metric="env_step")
        self.marker = run.path / WANDB_SAVED
        self.last_step = saved = int(self.marker.read_text()) if self.marker.is_file() else 0
        for kind, row in csv_rows(run.path, after=saved, through=run.resume_step):
            self.log(kind, row)

    def log(self, kind: str, row: dict[str, float]) -> None:
        self.run.log({"env_step": row["step"], **{f"{kind}/{k}": v for k, v in row.items() if k != "step"}})
        self.last_step = int(row["step"])

    def summary(self, values: dict[str, float]) -> None:
        self.run.summary.update(values)

    def close(self, status: str) -> None:
        if status == "interrupted":
            self.run.mark_preempting()
        self.run.finish(exit_code=0 if status == "completed" else 1)
        self.marker.write_text(str(self.last_step))


def csv_rows(run_dir: Path, after: int, through: int) -> list[tuple[str, dict[str, float]]]:
    """The rows of train.csv and eval.csv with after < step <= through, in step order (train before eval)."""
    rows = []
    for kind in ("train", "eval"):
        path = run_dir / f"{kind}.csv"
        if path.is_file():
            with open(path, newline="") as f:
                for line in csv.DictReader(f):
                    row = {k: float(v) if v != "" else math.nan for k, v in line.items()}
                    if after < row["step"] <= through:
                        rows.append((kind, row))
    return sorted(rows, key=lambda item: item[1]["step"])


MLFLOW_STATUS = {"completed": "FINISHED", "failed": "FAILED", "interrupted": "KILLED"}
MLFLOW_RUN_TAG = "rdr.run_dir"
MLFLOW_PARAMS_PER_CALL = 100  # MLflow's limit for one log_batch


class Mlflow:
    def __init__(self, options: MlflowConfig, run: TrackedRun) -> None:
        from mlflow import MlflowClient
        from mlflow.entities import Param

        uri = mlflow_uri(options, run.run_root)
        db = sqlite_path(uri)
        self.lock = _file_lock(db.with_name(db.name + ".lock")) if db is not None else nullcontext
        with self.lock():  # one process at a time creates the database, the experiment, the run
            if db is not None:
                db.parent.mkdir(parents=True, exist_ok=True)
            self.client = MlflowClient(tracking_uri=uri)
            name = options.experiment or run.sweep
            experiment = self.client.get_experiment_by_name(name)
            if experiment is None:
                artifacts = (run.run_root / "mlflow-artifacts").absolute().as_uri() if options.tracking_uri is None \
                    else None
                experiment_id = self.client.create_experiment(name, artifact_location=artifacts)
            else:
                experiment_id = experiment.experiment_id
            found = self.client.search_runs([experiment_id], max_results=1,
                                            filter_string=f"tags.`{MLFLOW_RUN_TAG}` = '{run.path.absolute()}'")
            if found:
                self.run_id = found[0].info.run_id
                self.client.update_run(self.run_id, status="RUNNING")
            else:
                created = self.client.create_run(experiment_id, run_name=run.name,
                                                 tags={MLFLOW_RUN_TAG: str(run.path.absolute())})
                self.run_id = created.info.run_id
                params = [Param(k, v) for k, v in mlflow_params(run.config).items()]
                for start in range(0, len(params), MLFLOW_PARAMS_PER_CALL):
                    self.client.log_batch(self.run_id, params=params[start:start + MLFLOW_PARAMS_PER_CALL])
            # Rows an earlier attempt logged past the checkpoint are recomputed identically on resume: skip them.
            self.logged = {kind: self._last_step(f"{kind}/{column}")
                           for kind, column in (("train", "update"), ("eval", "return_mean"))}

    def _last_step(self, key: str) -> int:
        return max((m.step for m in self.client.get_metric_history(self.run_id, key)), default=-1)

    def log(self, kind: str, row: dict[str, float]) -> None:
        from mlflow.entities import Metric

        step = int(row["step"])
        if step <= self.logged[kind]:
            return
        now = int(time.time() * 1000)
        metrics = [Metric(f"{kind}/{k}", float(v), now, step) for k, v in row.items() if k != "step"]
        with self.lock():
            self.client.log_batch(self.run_id, metrics=metrics)

    def summary(self, values: dict[str, float]) -> None:
        with self.lock():
            for key, value in values.items():
                self.client.log_metric(self.run_id, key, float(value))

    def close(self, status: str) -> None:
        with self.lock():
            self.client.set_terminated(self.run_id, MLFLOW_STATUS[status])


def _file_lock(path: Path):
    """A context-manager factory: an exclusive lock on `path` across processes (sqlite has one writer)."""

    @contextmanager
    def locked() -> Iterator[None]:
        with open(path, "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    return locked


BACKENDS = {"tensorboard": TensorBoard, "wandb": Wandb, "mlflow": Mlflow}


# ----- the sink -------------------------------------------------------------------------------------
class Trackers:
    """The open backends as one RowSink; a context manager that closes them however the run ends."""

    def __init__(self, backends: dict[str, Backend]) -> None:
        self.backends = backends

    def __call__(self, kind: str, row: dict[str, float]) -> None:
        for name, backend in list(self.backends.items()):
            try:
                backend.log(kind, row)
            except Exception as err:  # a tracker never stops the run: the CSV files hold every row
                self._drop(name, f"logging failed at step {row.get('step')}", err)

    def summary(self, values: dict[str, float]) -> None:
        for name, backend in list(self.backends.items()):
            try:
                backend.summary(values)
            except Exception as err:
                self._drop(name, "the summary failed", err)

    def _drop(self, name: str, what: str, err: Exception) -> None:
        log.warning("logger=%s: %s (%s: %s); the run goes on without it, train.csv and eval.csv stay complete",
                    name, what, type(err).__name__, err)
        backend = self.backends.pop(name)
        with suppress(Exception):  # it is already broken; the warning above said so
            backend.close("failed")

    def __enter__(self) -> Trackers:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        # Preemption, Ctrl-C and SystemExit are BaseExceptions: the run stops and resumes later.
        status = "completed" if exc is None else "failed" if isinstance(exc, Exception) else "interrupted"
        for name, backend in list(self.backends.items()):
            try:
                backend.close(status)
            except Exception as err:
                log.warning("logger=%s: closing failed (%s: %s)", name, type(err).__name__, err)
        self.backends.clear()


def open_trackers(cfg: Config, run_dir: Path, resume_step: int) -> Trackers:
    """Open every selected backend for the run in `run_dir` (resuming from `resume_step`). Opening is not
    forgiven: a backend that cannot start fails the run before its first step, naming the backend."""
    run = tracked_run(cfg, run_dir, resume_step)
    trackers = Trackers({})
    for name in selected(cfg):
        try:
            trackers.backends[name] = BACKENDS[name](getattr(cfg.logger, name), run)
        except Exception as err:
            trackers.__exit__(type(err), err, None)
            raise TrackingError(f"logger={name}: could not start ({type(err).__name__}: {err})") from err
    return trackers


class TrackingError(RuntimeError):
    """A selected tracking backend could not start."""
