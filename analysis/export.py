"""``python -m analysis export RUNS... logger=[tensorboard,wandb,mlflow] [logger.KEY=VALUE ...]``: the CSV files
of finished runs replayed into tracking backends.

A launch skips a completed run, so a logger added to a sweep's command later never sees the runs that had
finished. This sends them: every completed (or pruned) run under RUNS gets, in each backend the logger
overrides select (written as launch.py takes them), the rows of train.csv and eval.csv that backend lacks, through
the sinks a live run uses (rdr/recording/tracking.py): TensorBoard event files in the run directory, the W&B run whose
id derives from the directory, the MLflow run tagged with it in the sweep's experiment. Running it again sends
nothing. Unfinished runs are left out: they resume, with the logger on their command, and it tracks them then.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.errors import HydraException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from analysis.runs import RunSet
from rdr.config.schema import Config, LoggerConfig
from rdr.messages.wording import plural
from rdr.recording import tracking
from rdr.storage.records import RESULT, read_json
from rdr.storage.run_record import ENDED, Status

OVERRIDE_PREFIXES = ("logger=", "logger.", "+logger")


class ExportError(Exception):
    """A request export cannot carry out; printed as one message, nothing sent."""


def take_overrides(args: argparse.Namespace) -> None:
    """Split the positionals into run roots (args.runs) and logger overrides (args.overrides)."""
    given = [str(a) for a in args.runs]
    args.overrides = [a for a in given if a.startswith(OVERRIDE_PREFIXES)]
    args.runs = [Path(a) for a in given if not a.startswith(OVERRIDE_PREFIXES)]
    if not any(o.startswith("logger=") for o in args.overrides):
        raise ExportError("name the backends as launch.py takes them, e.g. logger=[tensorboard] or "
                          "logger=[tensorboard,wandb,mlflow] (and logger.wandb.mode=online ...)")
    if not args.runs:
        raise ExportError("give the sweep roots or run directories to export")


@dataclass
class LoggerOnly:
    """A primary config of the logger group alone, typed as Config types it: composing it needs no algorithm's
    schema, so export never imports the algorithms. Its default is replaced: take_overrides requires logger=."""

    defaults: list[Any] = field(default_factory=lambda: ["_self_", {"logger": ["csv"]}])
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def compose_logger(overrides: list[str]) -> LoggerConfig:
    """The logger group composed from conf/logger/ with these overrides, as a launch composes it."""
    from hydra import compose, initialize_config_module
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="rdr_export_logger", node=LoggerOnly)
    try:
        with initialize_config_module("rdr_conf", version_base="1.3"):
            logger = OmegaConf.to_object(compose("rdr_export_logger", overrides=overrides)).logger
    except (HydraException, OmegaConfBaseException) as err:
        raise ExportError(f"{' '.join(overrides)}: {err}") from None
    if not tracking.selected_backends(logger):
        raise ExportError(f"{' '.join(overrides)} selects no backend besides the CSV files: name one, e.g. "
                          "logger=[tensorboard]")
    return logger


def run_config(run_dir: Path, logger: LoggerConfig) -> Config:
    """The run's stored config with this logger, its run root the folder that holds its sweep directory (so the
    backends find what a live run of it would have written: the W&B id, the MLflow store and experiment). The algo
    node stays the stored mapping: the backends read it as values only, so no algorithm's schema is needed."""
    stored = read_json(run_dir / RESULT)["config"]
    try:
        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(Config), stored))
    except OmegaConfBaseException as err:
        raise ValueError(f"{run_dir / RESULT}: the stored config does not fit this code's schema: {err}") from None
    run_dir = run_dir.resolve()
    sweep_dir = next((p for p in run_dir.parents if p.name == cfg.sweep), run_dir.parent)
    cfg.logger, cfg.run_root = logger, str(sweep_dir.parent)
    return cfg


def export(args: argparse.Namespace, runset: RunSet) -> None:
    """Check every run's config and the backends first (nothing is sent if any cannot be used), then send."""
    logger = compose_logger(args.overrides)
    finished = [r for r in runset.runs if r.status in ENDED]
    configs, problems = {}, set()
    for run in finished:
        try:
            configs[run.path] = run_config(run.path, logger)
        except (OSError, ValueError, KeyError) as err:
            problems.add(f"{run.path}: {err}")
            continue
        problems.update(tracking.problems(configs[run.path]))
    if problems:
        raise ExportError("nothing was sent:\n  " + "\n  ".join(sorted(problems)))
    totals = {name: [0, 0] for name in tracking.selected_backends(logger)}  # runs sent, rows sent
    failed = []
    for run in finished:
        try:
            sent = tracking.backfill(configs[run.path], run.path,
                                     run.final_return if run.status == Status.COMPLETED else None)
        except Exception as err:  # a backend's own error (a server, a locked store): the next run may go through
            failed.append(f"{run.path}: {type(err).__name__}: {err}")
            continue
        for name, rows in sent.items():
            totals[name][0] += 1
            totals[name][1] += rows
        done = ", ".join(f"{name} {plural(rows, 'row')}" for name, rows in sent.items()) or "nothing lacking"
        print(f"{done}: {run.path}", file=sys.stderr)
    left = len(runset.runs) - len(finished)
    if any(rows for _, rows in totals.values()):
        text = "; ".join(f"{name}: {plural(rows, 'row')} of {plural(n, 'run')}" for name, (n, rows) in totals.items())
    else:
        text = f"nothing to send: {', '.join(totals)} already {'holds' if len(totals) == 1 else 'hold'} every row"
    print(f"{plural(len(finished), 'finished run')}: {text}"
          + (f"; {plural(left, 'unfinished run')} left out (tracked when they resume)" if left else ""))
    if failed:
        raise ExportError(f"{plural(len(failed), 'run')} could not be sent (rerun to retry them):\n  "
                          + "\n  ".join(failed))
