"""Run directories of the layout before run paths named their budget.

A run used to live in runs/<sweep>/<algo>/<env>/...; it now lives in runs/<sweep>/<budget>/<algo>/<env>/...
(rdr.config.schema.run_path; CHANGELOG.md), so runs of one configuration at two budgets no longer claim one directory. A
launch whose run directory is still empty looks at the old place, the same path without the budget segment: if a run
of the same experiment (its stored identity, which holds the budget) lives there, the launch moves it to the
new place and goes on as if it had always been there (skip, resume). A directory of another experiment at the
old place (another budget's run, say) is left where it is: its own configuration's launch moves it.
"""

from __future__ import annotations

import os
from pathlib import Path

from rdr.config.identity import RunDirectoryConflict, check_same_experiment
from rdr.config.schema import Config
from rdr.storage.records import RESULT, RunDirectory, RunRecordUnreadable

LOG_SUFFIX = ".log"  # Hydra's job log (launch.log): the old one is kept, this launch's lines after it
LOCK = ".lock"


def old_location(path: Path, cfg: Config) -> Path | None:
    """Where the code before the budget segment put the run that belongs at `path`: the same path without the
    budget segment below the sweep directory. None where `path` is not such a run path (an explicit
    hydra.run.dir elsewhere)."""
    sweep_dir = _sweep_dir(cfg)
    try:
        below = path.absolute().relative_to(sweep_dir).parts
    except ValueError:
        return None
    if len(below) < 2 or below[0] != cfg.budget.name:
        return None
    return sweep_dir.joinpath(*below[1:])


def holds_run(directory: RunDirectory) -> bool:
    return directory.result_path.exists() or directory.checkpoint_path.exists()


def find_old(directory: RunDirectory, cfg: Config, identity: dict) -> RunDirectory | None:
    """The run of this experiment at the old place, if `directory` holds none yet; changes nothing."""
    if holds_run(directory):
        return None
    old = old_location(directory.path, cfg)
    if old is None or not (old / RESULT).is_file():
        return None
    found = RunDirectory(old)
    try:
        stored = found.read_result()
        check_same_experiment(str(old), stored.identity, identity)
    except (RunRecordUnreadable, RunDirectoryConflict):
        return None  # not this experiment's run (or not readable as one): not ours to move
    return found


def move_old(directory: RunDirectory, cfg: Config, identity: dict) -> None:
    """Move the run of this experiment from the old place into `directory` (whose lock the caller holds), and
    say so; nothing happens if there is none. Refused (RunDirectoryBusy) while a process still trains there."""
    old = find_old(directory, cfg, identity)
    if old is None:
        return
    with old.lock():
        old.discard_hydra_files()  # of a launch there that never finished; nothing runs there now
        directory.path.mkdir(parents=True, exist_ok=True)
        for item in sorted(old.path.iterdir()):
            target = directory.path / item.name
            if item.name == LOCK:
                continue
            if item.suffix == LOG_SUFFIX and target.exists():
                target.write_bytes(item.read_bytes() + target.read_bytes())  # this launch's log lines after the old
                item.unlink()
            else:
                os.replace(item, target)
        (old.path / LOCK).unlink(missing_ok=True)
    _remove_empty(old.path, stop=_sweep_dir(cfg))
    print(f"moved {old.path} to {directory.path}: run directories now begin with the budget "
          f"(runs/<sweep>/<budget>/...; CHANGELOG.md)")


def _sweep_dir(cfg: Config) -> Path:
    return (Path(cfg.run_root) / cfg.sweep).absolute()


def _remove_empty(path: Path, stop: Path) -> None:
    """Remove `path` and every parent that is left empty, up to `stop` (kept)."""
    while path != stop and path.is_dir() and not any(path.iterdir()):
        path.rmdir()
        path = path.parent

