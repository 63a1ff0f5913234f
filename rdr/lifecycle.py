"""A run's lifecycle around the training loop (rdr/train.py): validate the config, claim the run directory, decide
whether to skip, resume or refuse, place the run on its device, and record in result.json how it ended.

`run(cfg)` is the entry point of every run: launch.py and rdr-train (through rdr/cli.py), the tuner's trials,
the tests. How a run ends, and the status (rdr.run_record.Status) result.json records:

    completed    the loop reached the budget; agent.pt holds the trained networks
    interrupted  a preemption signal or Ctrl-C (PreemptionGuard): a checkpoint was saved at the step it arrived,
                 and rerunning the command resumes; or a second Ctrl-C stopped the run at once, and the rerun
                 resumes from its last checkpoint
    StopRun's    a row sink ended the run early with a status of its own (the tuner's pruner: pruned)
    diverged     the loop raised Diverged (a loss or a parameter became NaN or infinite)
    failed       anything else
"""

from __future__ import annotations

import math
import os
import random
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from contextlib import suppress
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from hydra.errors import CompactHydraException
from omegaconf import DictConfig, OmegaConf

from rdr import attempts, checkpoint, devices, digests, migrate, tracking
from rdr.build import run_parts
from rdr.config import Config, run_path
from rdr.identity import identity_of
from rdr.records import RunDirectory, provenance
from rdr.run_record import Status
from rdr.train import CheckpointError, Diverged, RowSink, Trainer
from rdr.validation import ConfigError, task_config, validate
from rdr.wording import plural


class StopRun(Exception):
    """Raised by a sink to end the run early (the tuner's pruner); the run is recorded with `status`
    (e.g. pruned), not as failed."""

    def __init__(self, status: Status, reason: str) -> None:
        super().__init__(reason)
        self.status = status


def signal_name(signum: int) -> str:
    return "Ctrl-C (SIGINT)" if signum == signal.SIGINT else signal.Signals(signum).name


class Preempted(BaseException):
    """A preemption signal or Ctrl-C arrived; a checkpoint was saved at `step`."""

    def __init__(self, signum: int, step: int) -> None:
        super().__init__(f"{signal_name(signum)} at step {step}; checkpoint saved")
        self.signum, self.step = signum, step


class RunInterrupted(KeyboardInterrupt):
    """A Ctrl-C that a run has handled: its state is recorded and the way to resume printed, so whoever catches it
    (rdr.cli, the tuner) only ends the process, without a traceback or a second message."""


class PreemptionGuard:
    """Turns SIGTERM, SIGUSR1 and SIGUSR2 (SLURM's preemption and time-limit warnings; submitit uses USR2) and
    SIGINT (Ctrl-C) into a flag that `check`, called by the loop after each step, acts on: the checkpoint is
    taken between two steps. A second Ctrl-C before then stops the run at once (KeyboardInterrupt). SIGINT is
    left alone where it is ignored (a job started in the background with `&` or nohup)."""

    SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2, signal.SIGINT)

    def __init__(self) -> None:
        self.signal: int | None = None
        self.previous: dict[int, object] = {}

    def __enter__(self) -> PreemptionGuard:
        if threading.current_thread() is threading.main_thread():  # handlers can only be set there
            for signum in self.SIGNALS:
                if signal.getsignal(signum) is not signal.SIG_IGN:
                    self.previous[signum] = signal.signal(signum, self._note)
        return self

    def _note(self, signum: int, frame: object) -> None:
        if signum == signal.SIGINT and self.signal is not None:
            raise KeyboardInterrupt  # the second Ctrl-C: stop now, without the checkpoint
        if self.signal is None:
            self.signal = signum
        if signum == signal.SIGINT:  # os.write: a print here could re-enter the progress bar's write to stderr
            os.write(2, b"\nCtrl-C: the run saves a checkpoint at this step and stops (Ctrl-C again stops it at once, "
                        b"and it resumes from its last checkpoint)\n")

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)

    def check(self, trainer: Trainer) -> None:
        """After a signal: checkpoint the run and stop it (Preempted)."""
        if self.signal is not None:
            trainer.save_checkpoint()
            raise Preempted(self.signal, trainer.progress.step)

    def pass_on(self, signum: int) -> None:
        """After the checkpoint: hand the signal to whoever handled it before (submitit requeues the job; Python's
        own Ctrl-C handler becomes RunInterrupted, which stops a sweep too), or end the process the way the signal
        would have."""
        handler = self.previous.get(signum)
        if handler is signal.default_int_handler:
            raise RunInterrupted
        if callable(handler):
            handler(signum, None)
        raise SystemExit(128 + signum)


def to_config(cfg: DictConfig | Config) -> Config:
    """The typed config of a run; a composed one is checked on the way (rdr.validation.task_config: unknown keys,
    values that do not resolve)."""
    return cfg if isinstance(cfg, Config) else task_config(cfg)


def default_run_dir(cfg: Config) -> Path:
    """Where Hydra would put this run (used when `run` is called without Hydra, e.g. from tests)."""
    tail = run_path(cfg.budget.name, cfg.algo.name, cfg.env.name, cfg.beta, cfg.n_actors, cfg.algo.default_actors,
                    cfg.seed)
    return Path(cfg.run_root) / cfg.sweep / tail


def hydra_run_dir() -> Path | None:
    """The directory Hydra made for this job; None outside a Hydra job (a HydraConfig left by compose() in
    the same process has no output directory)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized() or OmegaConf.is_missing(HydraConfig.get().runtime, "output_dir"):
        return None
    return Path(HydraConfig.get().runtime.output_dir)


def run(cfg: DictConfig | Config, run_dir: str | Path | None = None, sinks: Sequence[RowSink] = ()) -> float:
    """Validate, then train (or resume from a verified checkpoint, or skip a completed or diverged run) in the
    run directory; the final return (NaN for a skipped diverged run). `sinks` receive every logged row (see
    RowSink). A refused launch changes nothing in the directory and leaves no .hydra_pending/ behind."""
    try:
        config = to_config(cfg)
        n_actors, device = validate(config)
    except ConfigError:
        made_by_hydra = None if run_dir else hydra_run_dir()
        if made_by_hydra is not None:  # Hydra made the directory before calling run: leave no trace of the refusal
            RunDirectory(made_by_hydra).remove_if_refused()
        raise
    directory = RunDirectory(run_dir or hydra_run_dir() or default_run_dir(config))
    identity = identity_of(config, n_actors, device.type)
    try:
        with directory.lock():
            migrate.move_old(directory, config, identity)  # a run of the layout before the budget segment
            stored = directory.check_identity(identity)  # result.json, read once
            skipped = skip_reason(stored, config.retry)
            if skipped:
                directory.discard_hydra_files()
                damaged = digests.completed_run_problems(directory.path, stored) if stored["status"] == "completed" \
                    else []
                print(f"skipped: {directory.path} {skipped}"
                      + tracking.skip_notice(config, directory.path, stored.get("status")))
                for line in damaged:
                    print(f"warning: {line}", file=sys.stderr)
                return stored["final_return"] if stored.get("status") == "completed" else math.nan
            with devices.placed(device, config.jobs_per_gpu) as placed:
                if config.threads is not None:  # before result.json records the threads the run uses
                    torch.set_num_threads(config.threads)

                def build() -> Trainer:
                    return _build(directory, config, n_actors, placed, sinks)

                # verifies everything a resume reads, and restores it, before anything is changed
                found = None if config.retry == "restart" else checkpoint.find(
                    directory, identity, restore=lambda verified: _restore(build, verified))
                directory.adopt_hydra_files()
                return _train_in(directory, config, n_actors, placed, identity, stored, found,
                                 found.restored if found else build)
    except CompactHydraException:  # busy, another experiment's files, a checkpoint that fails verification
        with suppress(OSError):  # a read-only directory: the refusal is the message, not this clean-up
            directory.discard_hydra_files()
        raise
    except OSError as err:  # a file written before this attempt's record (the lock, the record itself)
        raise StorageFailed(_storage_message(directory, err, None)) from None


def skip_reason(stored: dict | None, retry: str | None) -> str | None:
    """Why a rerun leaves the run alone: it completed (never trained again), or it diverged and no retry
    was asked for."""
    if stored is None:
        return None
    if stored.get("status") == Status.COMPLETED:
        final = stored["final_return"]
        return f"already completed (final return {final:.3f})" if final is not None else "already completed"
    if stored.get("status") == Status.DIVERGED and retry is None:
        return (f"diverged ({stored.get('error')}); rerun with retry=diverged to resume it from its last good "
                "checkpoint, or retry=restart to start it again from step 0")
    return None


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _record(cfg: Config, n_actors: int, device: torch.device, identity: dict,
            found: checkpoint.Verified | None, directory: RunDirectory) -> dict:
    """result.json of a run that starts (or resumes) now: status running."""
    record = {"status": Status.RUNNING, "algo": cfg.algo.name, "env": cfg.env.name, "beta": cfg.beta,
              "n_actors": n_actors, "seed": cfg.seed, "sweep": cfg.sweep, "budget": cfg.budget.name,
              "final_return": None, "steps": 0, "total_steps": cfg.budget.total_steps, "wall_time_s": None,
              "env_steps_per_s": None, "error": None, "traceback": None, "device": str(device),
              "torch_threads": torch.get_num_threads(), **provenance(), "started_at": _now(), "finished_at": None,
              "identity": identity, "config": OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)}
    if found is not None:
        logs = checkpoint.logs_of(found.state)
        repaired = [] if logs is None else digests.log_repairs(directory.path, logs, found.step, found.path.name)
        record["resumed_from"] = {"file": found.path.name, "step": found.step, "rejected": found.rejected,
                                  "repaired": repaired}
    return record


def _build(directory: RunDirectory, cfg: Config, n_actors: int, device: torch.device,
           sinks: Sequence[RowSink]) -> Trainer:
    """A trainer for the run as it starts from step 0 (seeded; it touches no file)."""
    seed_everything(cfg.seed)
    return Trainer(cfg, run_parts(cfg, n_actors, device), directory, sinks)


def _restore(build: Callable[[], Trainer], found: checkpoint.Verified) -> Trainer:
    """A trainer restored from a verified checkpoint; RestoreFailed if this code cannot take its state."""
    trainer = build()
    try:
        trainer.restore(found.state, found.header["replay"])
    except Exception as err:  # a chunk that does not decode, a state dict of other shapes, a missing entry
        raise checkpoint.RestoreFailed(str(err)) from err
    return trainer


def _resume(directory: RunDirectory, found: checkpoint.Verified | None, record: dict) -> None:
    """Put the logs to the restored checkpoint's step (from its copy of them; a checkpoint written before
    checkpoints carried one: trimmed); without a checkpoint, clear what an earlier attempt left (retry=restart,
    or the files of a save that never committed)."""
    if found is None:
        print(f"run directory: {directory.path}")
        directory.remove_checkpoint()
        directory.eval_log.remove()
        directory.train_log.remove()
        return
    checkpoint.set_aside_rejected(directory, found)
    logs = checkpoint.logs_of(found.state)
    for csv_log in (directory.eval_log, directory.train_log):
        if logs is None:
            csv_log.trim_after(found.step)
        else:
            csv_log.restore(logs.get(csv_log.name, b""))
    for line in found.rejected + record["resumed_from"]["repaired"]:
        print(f"warning: {line}", file=sys.stderr)
    fallback = f" (the previous good checkpoint, {found.path.name}; logs trimmed to it)"
    print(f"resuming {directory.path} from step {found.step}"
          + (fallback if found.path != directory.checkpoint_path else ""))


class StorageFailed(RuntimeError, CompactHydraException):
    """A file of the run could not be written (a full disk, a read-only directory, a quota); the message says which,
    how result.json records the run, and what to do."""


def _train_in(directory: RunDirectory, cfg: Config, n_actors: int, device: torch.device, identity: dict,
              stored: dict | None, found: checkpoint.Verified | None,
              trainer: Trainer | Callable[[], Trainer]) -> float:
    """Train the run to its budget (`trainer`: restored from `found`, or a factory of a fresh one) and record how it
    ended."""
    record = _record(cfg, n_actors, device, identity, found, directory)
    attempts.begin(record, stored, found.step if found is not None else 0)
    directory.write_result(record)
    with PreemptionGuard() as guard:
        try:
            trainer = trainer if isinstance(trainer, Trainer) else trainer()
            trainer.sinks.append(attempts.Progress(directory, record))
            _resume(directory, found, record)
            with tracking.open_trackers(cfg, directory.path, trainer.progress.step) as trackers:
                trainer.sinks.append(trackers)
                trainer.on_checkpoint.append(trackers.commit)
                trainer.train(after_step=guard.check)
                trackers.summary({"final_return": trainer.final_return()})
            _complete(directory, cfg, trainer, record)
        except Preempted as stop:
            record.update(status=Status.INTERRUPTED, error=str(stop), steps=stop.step, finished_at=_now())
            _write_final_record(directory, record, trainer)
            print(f"{stop}: rerun the same command to resume {directory.path}")
            guard.pass_on(stop.signum)
        except KeyboardInterrupt:  # a second Ctrl-C (or one no guard caught): no checkpoint at this step
            step = trainer.progress.step if isinstance(trainer, Trainer) else 0
            last = _checkpoint_step(directory)
            record.update(status=Status.INTERRUPTED, steps=step, finished_at=_now(),
                          error=f"stopped at once by Ctrl-C at step {step}; the last checkpoint is step {last}")
            _write_final_record(directory, record, trainer)
            print(f"stopped at once at step {step} by a second Ctrl-C: rerun the same command to resume "
                  f"{directory.path} from its last checkpoint (step {last})")
            raise RunInterrupted from None
        except StopRun as stop:
            record.update(status=stop.status, error=str(stop), steps=trainer.progress.step, finished_at=_now())
            _write_final_record(directory, record, trainer)
            if not cfg.keep_checkpoint:
                directory.remove_checkpoint()  # a stopped run is not resumed; its replay buffer can be GBs
            raise
        except BaseException as err:  # SystemExit included: the record must say the run did not finish
            status = Status.DIVERGED if isinstance(err, Diverged) else Status.FAILED
            steps = trainer.progress.step if isinstance(trainer, Trainer) else 0
            record.update(status=status, error=f"{type(err).__name__}: {err}", traceback=traceback.format_exc(),
                          steps=steps, finished_at=_now(), final_return=None)  # a completion that failed included
            for key in (digests.FILES_KEY, digests.FILES_DIGEST_KEY):
                record.pop(key, None)
            recorded = _write_final_record(directory, record, trainer)
            if _storage_refused(err):
                raise StorageFailed(_storage_message(directory, err, recorded)) from err
            raise
    result = record["final_return"]
    print(f"final return {result:.3f}  ({cfg.algo.name} on {cfg.env.name}, beta={cfg.beta}, "
          f"{plural(n_actors, 'actor')}, seed {cfg.seed})\nrun directory: {directory.path}")
    if guard.signal is not None:  # it came after the last step: the run is complete, and the process still stops
        guard.pass_on(guard.signal)
    return result


def _complete(directory: RunDirectory, cfg: Config, trainer: Trainer, record: dict) -> None:
    """Write agent.pt and the completed record, which vouches for the files a later command reads."""
    for csv_log in (directory.eval_log, directory.train_log):
        if csv_log.repair():
            print(f"warning: {csv_log.path} was changed while the run ran; rewritten with the rows the run logged",
                  file=sys.stderr)
    checkpoint.save(directory.agent_path, trainer.agent.state_dict())
    record.update(status=Status.COMPLETED, final_return=trainer.final_return(), steps=trainer.progress.step,
                  finished_at=_now())
    attempts.close(record, trainer.wall_time)
    record.update(digests.vouched_files(directory.path))
    directory.write_result(record)
    if not cfg.keep_checkpoint:
        directory.remove_checkpoint()  # agent.pt keeps the trained networks; the replay buffer can be GBs


def _storage_refused(err: BaseException) -> bool:
    """Whether the storage, not the code, ended the run: an OSError, or an error raised because of one (a checkpoint
    that could not be written, a tracker that could not open its files)."""
    return isinstance(err, (OSError, CheckpointError)) or isinstance(err.__cause__, OSError)


def _storage_message(directory: RunDirectory, err: BaseException, recorded: bool | None) -> str:
    """`recorded`: whether result.json now says failed; None: the write failed before this attempt touched it."""
    if recorded is None:
        where = f"{directory.result_path} was not changed by this launch"
    elif recorded:
        where = f"{directory.result_path} records the run as failed"
    else:
        where = (f"{directory.result_path} could not be updated either, so it still says running (`python -m "
                 "analysis status` shows the run as interrupted once its files are stale)")
    return (f"{err}\n{where}; nothing of the failed write was left behind. Free space (or make {directory.path} "
            "writable) and rerun the same command: it resumes from the last good checkpoint.")


def _checkpoint_step(directory: RunDirectory) -> int:
    """The step the newest checkpoint on disk resumes from (0 without one); read, not verified."""
    for path in (directory.checkpoint_path, directory.previous_checkpoint_path):
        try:
            return checkpoint.peek_step(path)
        except (OSError, ValueError, checkpoint.Damaged):
            continue
    return 0


def _write_final_record(directory: RunDirectory, record: dict, trainer: Trainer | Callable[[], Trainer]) -> bool:
    """Record how the run ended; if even that fails (disk full), say so without hiding the first error."""
    # None: the attempt ended before its loop began (or before its trainer was built)
    started = trainer.started_at if isinstance(trainer, Trainer) else None
    attempts.close(record, None if started is None else time.perf_counter() - started)
    try:
        directory.write_result(record)
    except OSError as err:
        print(f"could not update {directory.result_path}: {err}", file=sys.stderr)
        return False
    return True


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")
