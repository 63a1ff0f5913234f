"""result.json as one attempt of a run writes it: the running record it opens with (a resume's included), the
completed record, which vouches for the files a later command reads, and the record of an attempt that ended
otherwise (how it ended: rdr.run.outcomes)."""

from __future__ import annotations

import sys
import time
from datetime import datetime, timezone

import torch
from omegaconf import OmegaConf

from rdr.config.schema import Config
from rdr.loop.train import Trainer
from rdr.storage import attempts, checkpoint, digests
from rdr.storage.records import RunDirectory, provenance
from rdr.storage.run_record import ResumedFrom, RunRecord, Status


def opening(cfg: Config, n_actors: int, device: torch.device, identity: dict, found: checkpoint.Verified | None,
            directory: RunDirectory) -> RunRecord:
    """result.json of a run that starts (or resumes) now: status running."""
    record = RunRecord(status=Status.RUNNING, algo=cfg.algo.name, env=cfg.env.name, beta=cfg.beta,
                       n_actors=n_actors, seed=cfg.seed, sweep=cfg.sweep, budget=cfg.budget.name,
                       final_return=None, steps=0, total_steps=cfg.budget.total_steps, wall_time_s=None,
                       env_steps_per_s=None, error=None, traceback=None, device=str(device),
                       torch_threads=torch.get_num_threads(), **provenance(), started_at=now(), finished_at=None,
                       identity=identity, config=OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True))
    if found is not None:
        logs = checkpoint.logs_of(found.state)
        repaired = [] if logs is None else digests.log_repairs(directory.path, logs, found.step, found.path.name)
        record.resumed_from = ResumedFrom(file=found.path.name, step=found.step, rejected=found.rejected,
                                          repaired=repaired)
    return record


def complete(directory: RunDirectory, cfg: Config, trainer: Trainer, record: RunRecord) -> None:
    """Write agent.pt and the completed record, which vouches for the files a later command reads."""
    directory.repair_logs()
    checkpoint.save(directory.agent_path, trainer.agent.state_dict())
    record.end(Status.COMPLETED, trainer.progress.step, now())
    record.final_return = trainer.final_return()
    attempts.close(record, trainer.wall_time)
    record.files, record.files_sha256 = digests.vouched_files(directory.path)
    directory.write_result(record)
    if not cfg.keep_checkpoint:
        directory.remove_checkpoint()  # agent.pt keeps the trained networks; the replay buffer can be GBs


def write_ending(directory: RunDirectory, record: RunRecord, started: float | None) -> bool:
    """Record how the run ended (`started`: when its loop began, None if it never did); if even that fails (disk
    full), say so without hiding the first error."""
    attempts.close(record, None if started is None else time.perf_counter() - started)
    try:
        directory.write_result(record)
    except OSError as err:
        print(f"could not update {directory.result_path}: {err}", file=sys.stderr)
        return False
    return True


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")
