"""Tracking backends: TensorBoard, Weights & Biases and MLflow as sinks of the rows the loop logs.

The CSV files stay the source of truth (atomic, trimmed on resume, what `analysis` reads); a backend gets
each row of train.csv and eval.csv after it is written there, with the env step as its x axis, under
`train/<column>` and `eval/<column>`. Each backend's library is imported only when it is selected, and
`problems(cfg)` names a missing extra or an unwritable tracking directory before anything runs. A backend
that fails mid-run logs one warning and is dropped; the run goes on and the CSV files stay complete.

One tracker run per run directory, found again when the run resumes or is requeued, holding each step once
with the values of the attempt that logged it to the CSV files:
  tensorboard  event files in the run directory, every row flushed as it is logged; on resume `purge_step` hides
               the points logged after the checkpoint, so the curves have no duplicated or orphaned points.
  wandb        the run id is a hash of the run directory, with resume="allow"; finish() at the end of every
               job, so launcher workers that run several jobs never mix two runs.
  mlflow       a run tagged rdr.run_dir=<run directory> in the experiment named after the sweep; on resume it
               is reopened. params = the resolved config.
W&B and MLflow cannot take back a point, so they are `deferred`: a row reaches them once a checkpoint commits it
(or the run ends completed or pruned); rows logged after the last checkpoint by an attempt that dies are never
sent, and the next attempt recomputes them. Opening a deferred backend first sends the CSV rows past what it
holds (`held`) up to the checkpoint: the rows a killed attempt had committed but the backend had not saved.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, nullcontext, suppress
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Protocol

from omegaconf import OmegaConf

from rdr.config.identity import flatten
from rdr.config.schema import Config, LoggerConfig, MlflowConfig, TensorBoardConfig, WandbConfig
from rdr.messages import extras
from rdr.storage.records import whole_rows
from rdr.storage.run_record import ENDED, Status

log = logging.getLogger(__name__)

# The module each backend imports (rdr/messages/extras.py names the extra that installs it).
REQUIRES = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}
WANDB_MODES = ("offline", "online", "disabled")
MLFLOW_DB = "mlflow.db"  # the default store, under the run root: MLflow 3 refuses its old file store by default


@dataclass(frozen=True)
class TrackedRun:
    """What a backend needs to know about the run it tracks."""

    path: Path  # the run directory
    name: str  # its path below the sweep directory, e.g. demo/darc/nav2d_v1/beta0.001-n2/seed0
    group: str  # the name without its last segment (the seed): the run's cell
    sweep: str
    run_root: Path
    resume_step: int  # the checkpoint's step; 0 for a fresh start
    config: dict[str, Any]  # the resolved config


class Backend(Protocol):
    deferred: bool  # rows reach it only once a checkpoint (or the run's end) commits them

    def log(self, kind: str, row: dict[str, float]) -> None: ...

    def summary(self, values: dict[str, float]) -> None: ...

    def close(self, status: Status) -> None: ...  # how the run ended: any status but running

    @staticmethod
    def held(options: Any, run: TrackedRun) -> dict[str, int]: ...  # the last step of each kind of row it holds


def selected(cfg: Config) -> list[str]:
    """The backends besides the CSV files that the `logger` group selects."""
    return selected_backends(cfg.logger)


def selected_backends(logger: LoggerConfig) -> list[str]:
    return [name for name in REQUIRES if getattr(logger, name) is not None]


def problems(cfg: Config) -> list[str]:
    """Why the selected backends cannot run (a missing extra, a bad option, an unwritable directory)."""
    found = []
    for name in selected(cfg):
        message = extras.missing(f"logger={name}", REQUIRES[name])
        if message:
            found.append(message)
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
    deferred = False  # purge_step hides what a dead attempt logged past the checkpoint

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

    @staticmethod
    def held(options: TensorBoardConfig, run: TrackedRun) -> dict[str, int]:
        """The last step of each kind of row the run directory's event files hold, as TensorBoard reads them
        (points hidden by a later purge_step not counted)."""
        if not any(run.path.glob("events.out.tfevents.*")):
            return {}
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        events = EventAccumulator(str(run.path), size_guidance={"scalars": 0})
        events.Reload()
        return _last_steps((tag, event.step) for tag in events.Tags()["scalars"] for event in events.Scalars(tag))


def _last_steps(points: Iterable[tuple[str, int]]) -> dict[str, int]:
    """{"train": last step, "eval": last step} of (tag, step) points tagged train/... and eval/... (or train, eval)."""
    last: dict[str, int] = {}
    for tag, step in points:
        kind = tag.partition("/")[0]
        if kind in ("train", "eval"):
            last[kind] = max(last.get(kind, 0), int(step))
    return last


def wandb_id(run_dir: Path) -> str:
    """A W&B run id that every attempt of the run directory gets: a hash of its absolute path."""
    return hashlib.sha256(str(run_dir.resolve()).encode()).hexdigest()[:24]


WANDB_SAVED = ".wandb_saved_through"  # in the run directory: the last step a finished W&B attempt holds
WANDB_CLOSE_WAIT_S = 120.0  # at most this long for W&B's service to write an offline run's file after finish()


class Wandb:
    """W&B's service writes an attempt's rows to its offline file (or the server) in batches, so a hard kill
    (SIGKILL, the OOM killer) loses the last ones. What an offline run holds is read back from its files
    (`held`); every clean finish also notes the last step it logged (`.wandb_saved_through`), which is all an
    online run has to go on."""

    deferred = True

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
        self.offline = options.mode == "offline"
        self.marker = run.path / WANDB_SAVED
        self.last_step = int(self.marker.read_text()) if self.marker.is_file() else 0

    def log(self, kind: str, row: dict[str, float]) -> None:
        self.run.log({"env_step": row["step"], **{f"{kind}/{k}": v for k, v in row.items() if k != "step"}})
        self.last_step = max(self.last_step, int(row["step"]))

    def summary(self, values: dict[str, float]) -> None:
        self.run.summary.update(values)

    def close(self, status: Status) -> None:
        if status == Status.INTERRUPTED:
            self.run.mark_preempting()
        if status == Status.PRUNED:
            self.run.tags = (*(self.run.tags or ()), Status.PRUNED.value)
        sync_file = Path(self.run.settings.sync_file)
        self.run.finish(exit_code=0 if status in ENDED else 1)
        # finish() returns before W&B's service has written an offline run's file (under load it can hold only its
        # header when read at once); the note below must not claim rows the file does not hold yet.
        if self.offline and not _wait_for_exit_record(sync_file, WANDB_CLOSE_WAIT_S):
            log.warning("logger=wandb: %s was not complete %.0f s after the run finished; its rows are counted "
                        "again from the file when the run resumes", sync_file, WANDB_CLOSE_WAIT_S)
            return
        self.marker.write_text(str(self.last_step))

    @staticmethod
    def held(options: WandbConfig, run: TrackedRun) -> dict[str, int]:
        """Offline: the last step of each kind of row the run's offline files hold. Online: every row up to the step
        a finished attempt noted (rows are logged in step order)."""
        if options.mode == "offline":
            root = Path(options.dir or run.path) / "wandb"
            files = root.glob(f"offline-run-*-{wandb_id(run.path)}*/run-{wandb_id(run.path)}.wandb")
            return _last_steps((key, step) for path in files for key, step in wandb_history_points(path))
        marker = run.path / WANDB_SAVED
        step = int(marker.read_text()) if marker.is_file() else 0
        return {"train": step, "eval": step}


WANDB_BLOCK = 32768  # W&B's run files use LevelDB's log format: 32 KiB blocks of records with 7-byte headers
WANDB_FULL, WANDB_LAST = 1, 4  # record types: a whole record, the last fragment of one


def wandb_records(path: Path) -> Iterator[Any]:
    """The protobuf records of a W&B run file, in order; a record cut short (a killed writer) ends the file."""
    from wandb.proto.wandb_internal_pb2 import Record

    data, pos, parts = path.read_bytes(), 7, b""  # the file starts with a 7-byte header of its own
    while pos + 7 <= len(data):
        if WANDB_BLOCK - pos % WANDB_BLOCK < 7:  # a block's tail too short for a header is padding
            pos += WANDB_BLOCK - pos % WANDB_BLOCK
            continue
        length, kind = int.from_bytes(data[pos + 4:pos + 6], "little"), data[pos + 6]
        if pos + 7 + length > len(data):
            return
        parts += data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind in (WANDB_FULL, WANDB_LAST):
            yield Record.FromString(parts)
            parts = b""


def wandb_history_points(path: Path) -> Iterator[tuple[str, int]]:
    """(key, env_step) of every train/ and eval/ value the W&B run file holds."""
    for record in wandb_records(path):
        if record.HasField("history"):
            items = {item.key or "/".join(item.nested_key): item.value_json for item in record.history.item}
            if "env_step" in items:
                step = int(float(items["env_step"]))
                yield from ((key, step) for key in items if key.startswith(("train/", "eval/")))


def _wait_for_exit_record(path: Path, timeout: float) -> bool:
    """Whether W&B's file at `path` ends with its exit record (it is complete) within `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        if path.is_file() and any(record.HasField("exit") for record in wandb_records(path)):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)


def csv_rows(run_dir: Path, after: int | dict[str, int], through: float) -> list[tuple[str, dict[str, float]]]:
    """The rows of train.csv and eval.csv with after < step <= through (`after` per kind, or one for both), in step
    order (train before eval)."""
    rows = []
    for kind in ("train", "eval"):
        path = run_dir / f"{kind}.csv"
        first = after.get(kind, -1) if isinstance(after, dict) else after
        header, kept, _ = whole_rows(path.read_bytes().decode(errors="replace")) if path.is_file() else (None, [], 0)
        for line in kept:
            row = {k: float(v) if v != "" else math.nan for k, v in zip(header, line)}
            if first < row["step"] <= through:
                rows.append((kind, row))
    return sorted(rows, key=lambda item: item[1]["step"])


MLFLOW_STATUS = {Status.COMPLETED: "FINISHED", Status.PRUNED: "KILLED", Status.FAILED: "FAILED",
                 Status.DIVERGED: "FAILED", Status.INTERRUPTED: "KILLED"}  # every way a run ends
MLFLOW_STATUS_TAG = "rdr.status"  # the run's own word for how it ended (MLflow has no pruned or diverged)
MLFLOW_RUN_TAG = "rdr.run_dir"
MLFLOW_PARAMS_PER_CALL = 100  # MLflow's limit for one log_batch


class Mlflow:
    deferred = True  # a metric point cannot be taken back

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
            found = _mlflow_run(self.client, experiment_id, run)
            if found:
                self.run_id = found.info.run_id
                self.client.update_run(self.run_id, status="RUNNING")
            else:
                created = self.client.create_run(experiment_id, run_name=run.name,
                                                 tags={MLFLOW_RUN_TAG: str(run.path.absolute())})
                self.run_id = created.info.run_id
                params = [Param(k, v) for k, v in mlflow_params(run.config).items()]
                for start in range(0, len(params), MLFLOW_PARAMS_PER_CALL):
                    self.client.log_batch(self.run_id, params=params[start:start + MLFLOW_PARAMS_PER_CALL])

    def log(self, kind: str, row: dict[str, float]) -> None:
        from mlflow.entities import Metric

        step = int(row["step"])
        now = int(time.time() * 1000)
        metrics = [Metric(f"{kind}/{k}", float(v), now, step) for k, v in row.items() if k != "step"]
        with self.lock():
            self.client.log_batch(self.run_id, metrics=metrics)

    def summary(self, values: dict[str, float]) -> None:
        with self.lock():
            for key, value in values.items():
                self.client.log_metric(self.run_id, key, float(value))

    def close(self, status: Status) -> None:
        with self.lock():
            self.client.set_tag(self.run_id, MLFLOW_STATUS_TAG, status.value)
            self.client.set_terminated(self.run_id, MLFLOW_STATUS[status])

    @staticmethod
    def held(options: MlflowConfig, run: TrackedRun) -> dict[str, int]:
        """The last step of each kind the run's MLflow run holds; creates nothing (no store, no experiment)."""
        uri = mlflow_uri(options, run.run_root)
        db = sqlite_path(uri)
        if db is not None and not db.is_file():
            return {}
        client = _mlflow_client(uri)
        experiment = client.get_experiment_by_name(options.experiment or run.sweep)
        found = None if experiment is None else _mlflow_run(client, experiment.experiment_id, run)
        return {} if found is None else _mlflow_logged(client, found.info.run_id)


@lru_cache(maxsize=4)
def _mlflow_client(uri: str) -> Any:
    """One client per store and process: opening a sqlite store checks its schema, which a sweep that skips
    hundreds of completed runs would otherwise pay for each."""
    from mlflow import MlflowClient

    return MlflowClient(tracking_uri=uri)


def _mlflow_run(client: Any, experiment_id: str, run: TrackedRun) -> Any:
    """The MLflow run of this run directory (tagged with it), or None."""
    found = client.search_runs([experiment_id], max_results=1,
                               filter_string=f"tags.`{MLFLOW_RUN_TAG}` = '{run.path.absolute()}'")
    return found[0] if found else None


def _mlflow_logged(client: Any, run_id: str) -> dict[str, int]:
    """The last step of each kind of row logged to the MLflow run (-1: none), from a column every row has."""
    return {kind: max((m.step for m in client.get_metric_history(run_id, f"{kind}/{column}")), default=-1)
            for kind, column in (("train", "update"), ("eval", "return_mean"))}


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
StatusOf = Callable[[BaseException | None], Status]  # how a run that raised (or not: None) ends


class Trackers:
    """The open backends as one RowSink; a context manager that closes them however the run ends, with the status
    `status_of` gives (rdr.run.outcomes.status_of: the status result.json records, from the one table of endings).
    A deferred backend gets a row once `commit(step)` (a checkpoint) covers it, and only a row past what it held
    when opened."""

    def __init__(self, backends: dict[str, Backend], status_of: StatusOf,
                 held: dict[str, dict[str, int]] | None = None) -> None:
        self.backends = backends
        self.status_of = status_of
        self.held = held or {}
        self.pending: list[tuple[str, dict[str, float]]] = []

    def __call__(self, kind: str, row: dict[str, float]) -> None:
        if any(backend.deferred for backend in self.backends.values()):
            self.pending.append((kind, row))
        self._send(kind, row, deferred=False)

    def commit(self, step: float) -> None:
        """Send the deferred backends the rows up to `step`, which a checkpoint now holds."""
        ready = [item for item in self.pending if item[1]["step"] <= step]
        self.pending = [item for item in self.pending if item[1]["step"] > step]
        for kind, row in ready:
            self._send(kind, row, deferred=True)

    def _send(self, kind: str, row: dict[str, float], deferred: bool) -> None:
        for name, backend in list(self.backends.items()):
            if backend.deferred != deferred or row["step"] <= self.held.get(name, {}).get(kind, -1):
                continue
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
            backend.close(Status.FAILED)

    def __enter__(self) -> Trackers:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        status = self.status_of(exc)
        if status in ENDED:  # every row it logged is final, committed or not
            self.commit(math.inf)
        for name, backend in list(self.backends.items()):
            try:
                backend.close(status)
            except Exception as err:
                log.warning("logger=%s: closing failed (%s: %s)", name, type(err).__name__, err)
        self.backends.clear()


def open_trackers(cfg: Config, run_dir: Path, resume_step: int, status_of: StatusOf) -> Trackers:
    """Open every selected backend for the run in `run_dir` (resuming from `resume_step`), to be closed with the
    status `status_of` gives; a deferred one first gets the CSV rows up to the checkpoint that it lacks. Opening is
    not forgiven: a backend that cannot start fails the run before its first step, naming the backend."""
    run = tracked_run(cfg, run_dir, resume_step)
    trackers = Trackers({}, status_of)
    for name in selected(cfg):
        options, cls = getattr(cfg.logger, name), BACKENDS[name]
        try:
            held = cls.held(options, run) if cls.deferred else {"train": resume_step, "eval": resume_step}
            trackers.backends[name] = backend = cls(options, run)
            for kind, row in csv_rows(run_dir, after=held, through=resume_step):
                backend.log(kind, row)
        except Exception as err:
            trackers.__exit__(type(err), err, None)
            raise TrackingError(f"logger={name}: could not start ({type(err).__name__}: {err})") from err
        trackers.held[name] = {kind: max(held.get(kind, -1), resume_step) for kind in ("train", "eval")}
    return trackers


class TrackingError(RuntimeError):
    """A selected tracking backend could not start."""


# ----- runs that finished before a backend was added ------------------------------------------------------
def lacking(cfg: Config, run_dir: Path) -> dict[str, dict[str, int]]:
    """The selected backends that lack rows of the run's train.csv and eval.csv, each with the last step of each
    kind of row it holds (a kind it has none of: absent, or -1)."""
    run = tracked_run(cfg, run_dir, resume_step=0)
    last = _last_steps((kind, row["step"]) for kind, row in csv_rows(run_dir, after=-1, through=math.inf))
    found = {}
    for name in selected(cfg):
        held = BACKENDS[name].held(getattr(cfg.logger, name), run)
        if any(held.get(kind, 0) < step for kind, step in last.items()):
            found[name] = held
    return found


def backfill(cfg: Config, run_dir: Path, final_return: float | None) -> dict[str, int]:
    """Send every row of a finished run's CSV files that a selected backend lacks, through that backend's own
    sink as the run would have (then `final_return` as its summary); the number of rows each backend lacked. A
    backend that holds every row is not opened, so a second call sends nothing.

    Each backend is opened as a resume from the earliest step it lacks: TensorBoard hides what its event files
    hold past that step and gets those rows again, W&B continues its run, MLflow skips the rows it has."""
    sent = {}
    for name, held in lacking(cfg, run_dir).items():
        rows = csv_rows(run_dir, after=-1, through=math.inf)
        start = max(0, min(held.get(kind, 0) for kind in {kind for kind, _ in rows}))
        cls = BACKENDS[name]
        backend = cls(getattr(cfg.logger, name), tracked_run(cfg, run_dir, resume_step=start))
        # TensorBoard hides its points past `start` and gets them again; W&B and MLflow cannot take a point back
        after = held if cls.deferred else {"train": start, "eval": start}
        status = Status.FAILED
        try:  # unlike a live run's Trackers, an error here is the command's error: it propagates
            for kind, row in rows:
                if row["step"] > after.get(kind, -1):
                    backend.log(kind, row)
            if final_return is not None:
                backend.summary({"final_return": final_return})
            status = Status.COMPLETED
        finally:
            backend.close(status)
        sent[name] = sum(row["step"] > held.get(kind, 0) for kind, row in rows)
    return sent


def skip_notice(cfg: Config, run_dir: Path, status: Status) -> str:
    """For a completed run a launch skips: a line naming the selected backends that lack its rows (it finished
    before they were added) and the command that sends them; "" when none does, or the run did not complete."""
    if status != Status.COMPLETED or not selected(cfg):
        return ""
    try:
        names = list(lacking(cfg, run_dir))
    except Exception as err:  # a notice is advice: a backend that cannot be read must not fail the launch
        return f"\n  (could not check what logger={','.join(selected(cfg))} holds of this run: {err})"
    if not names:
        return ""
    return (f"\n  logger={','.join(names)} lacks rows of this run (it completed before the logger was added): "
            f"python -m analysis export {run_dir} logger=[{','.join(names)}]")
