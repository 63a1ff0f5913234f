"""A run's lifecycle around the training loop (rdr/loop/train.py): validate the config, claim the run directory, decide
whether to skip, resume or refuse, place the run on its device, and record in result.json how it ended.

`run(cfg)` is the entry point of every run: launch.py and rdr-train (through rdr/commands/launch.py), the tuner's
trials, the tests. It conducts; each job is a module of its own:

    rdr.run.rerun           skip a completed or diverged run, restore one from its checkpoint, put its logs back
    rdr.run.attempt_record  result.json as this attempt writes it: running, completed, or how it ended otherwise
    rdr.run.outcomes        how an exception maps to the status result.json records, and what follows (one table)
    rdr.run.signals         a preemption signal or Ctrl-C: a checkpoint at the step it arrives, then handed on
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from contextlib import suppress
from pathlib import Path

import numpy as np
import torch
from hydra.errors import CompactHydraException
from omegaconf import DictConfig, OmegaConf

from rdr.config.identity import identity_of
from rdr.config.schema import Config, run_path
from rdr.loop.train import RowSink, Trainer
from rdr.messages.wording import plural
from rdr.recording import tracking
from rdr.run import attempt_record, rerun
from rdr.run.outcomes import Ended, StorageFailed, ending_of, status_of, storage_message
from rdr.run.signals import PreemptionGuard
from rdr.setup import devices
from rdr.setup.build import run_parts
from rdr.setup.validation import ConfigError, task_config, validate
from rdr.storage import attempts, checkpoint, migrate
from rdr.storage.records import RunDirectory
from rdr.storage.run_record import RunRecord


def to_config(cfg: DictConfig | Config) -> Config:
    """The typed config of a run; a composed one is checked on the way (rdr.setup.validation.task_config: unknown keys,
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
            skipped = rerun.skip_reason(stored, config.retry)
            if skipped:
                return rerun.skip(directory, config, stored, skipped)
            with devices.placed(device, config.jobs_per_gpu) as placed:
                if config.threads is not None:  # before result.json records the threads the run uses
                    torch.set_num_threads(config.threads)

                def build() -> Trainer:
                    return _build(directory, config, n_actors, placed, identity, sinks)

                # verifies everything a resume reads, and restores it, before anything is changed
                found = None if config.retry == "restart" else checkpoint.find(
                    directory, identity, restore=lambda verified: rerun.restore(build, verified))
                directory.adopt_hydra_files()
                return _train_in(directory, config, n_actors, placed, identity, stored, found,
                                 (lambda: found.restored) if found else build)
    except CompactHydraException:  # busy, another experiment's files, a checkpoint that fails verification
        with suppress(OSError):  # a read-only directory: the refusal is the message, not this clean-up
            directory.discard_hydra_files()
        raise
    except OSError as err:  # a file written before this attempt's record (the lock, the record itself)
        raise StorageFailed(storage_message(directory, err, None)) from None


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _build(directory: RunDirectory, cfg: Config, n_actors: int, device: torch.device, identity: dict,
           sinks: Sequence[RowSink]) -> Trainer:
    """A trainer for the run as it starts from step 0 (seeded; it touches no file)."""
    seed_everything(cfg.seed)
    return Trainer(cfg, run_parts(cfg, n_actors, device), directory, identity, sinks)


def _train_in(directory: RunDirectory, cfg: Config, n_actors: int, device: torch.device, identity: dict,
              stored: RunRecord | None, found: checkpoint.Verified | None,
              make_trainer: Callable[[], Trainer]) -> float:
    """Train the run to its budget (`make_trainer`: the trainer restored from `found`, or a fresh one) and record how
    it ended (rdr.run.outcomes)."""
    record = attempt_record.opening(cfg, n_actors, device, identity, found, directory)
    attempts.begin(record, stored, found.step if found is not None else 0)
    directory.write_result(record)
    with PreemptionGuard() as guard:
        trainer: Trainer | None = None  # until built: an attempt that ends before ends at step 0, no loop begun
        try:
            trainer = make_trainer()
            trainer.sinks.append(attempts.AttemptRecorder(directory, record))
            rerun.rewind(directory, found, record)
            with tracking.open_trackers(cfg, directory.path, trainer.progress.step, status_of) as trackers:
                trainer.sinks.append(trackers)
                trainer.on_checkpoint.append(trackers.commit)
                trainer.train(after_step=guard.check)
                trackers.summary({"final_return": trainer.final_return()})
            attempt_record.complete(directory, cfg, trainer, record)
        except BaseException as err:  # SystemExit included: the record must say the run did not finish
            step, started = (0, None) if trainer is None else (trainer.progress.step, trainer.started_at)
            ended, ending = Ended(err, step, directory, cfg, guard), ending_of(err)
            ending.record(record, ended)
            ending.then(ended, attempt_record.write_ending(directory, record, started))
    result = record.final_return
    print(f"final return {result:.3f}  ({cfg.algo.name} on {cfg.env.name}, beta={cfg.beta}, "
          f"{plural(n_actors, 'actor')}, seed {cfg.seed})\nrun directory: {directory.path}")
    if guard.signal is not None:  # it came after the last step: the run is complete, and the process still stops
        guard.pass_on(guard.signal)
    return result
