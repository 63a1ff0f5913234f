"""Live progress of a sweep: one line per finished job (count done/total, status, final return, wall time,
run directory), and a closing count per status.

    [3/12] completed  final return -0.284  wall 41s  runs/default/demo/darc/nav2d_v1/beta0.001-n2/seed2

The platform's sweeper starts a ledger, `<sweep dir>/.progress.jsonl`, whose first line holds the number of
jobs. `SweepProgress`, a Hydra callback (conf/config.yaml, hydra.callbacks), runs at the end of every job in
the process that ran it: the launching process under the basic launcher, a worker process under joblib
(whose output reaches the same terminal), the job's own process under submitit. It appends the job to the
ledger under a lock, so parallel jobs count correctly, and prints the job's line.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections import Counter
from datetime import datetime
from pathlib import Path
from typing import Any

from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from rdr.messages.wording import plural
from rdr.storage.records import RESULT, RunDirectoryBusy, RunRecordUnreadable, atomic_write_bytes, read_json

LEDGER = ".progress.jsonl"  # of a job launched without a sweeper's ledger
LEDGER_ENV = "RDR_PROGRESS_LEDGER"
"""Set by the sweeper to its launch's own ledger, for the jobs it launches: workers inherit it, and SLURM jobs through
sbatch, so two launches of one sweep at once each count their own jobs."""


def start(sweep_dir: Path, total: int) -> None:
    """A fresh ledger for this launch of a sweep of `total` jobs (the sweeper calls it before the first job starts),
    a file of its own, named by the launching process and time."""
    sweep_dir.mkdir(parents=True, exist_ok=True)
    path = sweep_dir / f".progress.{time.time_ns()}.{os.getpid()}.jsonl"
    atomic_write_bytes(path, (json.dumps({"total": total}) + "\n").encode())
    os.environ[LEDGER_ENV] = str(path)


def ledger(sweep_dir: Path) -> Path:
    """This launch's ledger of the sweep in `sweep_dir`."""
    given = os.environ.get(LEDGER_ENV)
    return Path(given) if given and Path(given).parent == sweep_dir else sweep_dir / LEDGER


def record(sweep_dir: Path, entry: dict[str, Any]) -> tuple[int, int | None]:
    """Append a finished job to the ledger; (jobs finished so far, jobs in the sweep or None if unknown)."""
    with open(ledger(sweep_dir), "a+") as ledger_file:
        fcntl.flock(ledger_file, fcntl.LOCK_EX)
        try:
            ledger_file.write(json.dumps(entry) + "\n")
            ledger_file.flush()
            ledger_file.seek(0)
            text = ledger_file.read()
        finally:
            fcntl.flock(ledger_file, fcntl.LOCK_UN)
    return _counted(text)


def count(sweep_dir: Path) -> tuple[int, int | None]:
    """(jobs finished so far, jobs in the sweep or None if unknown), without recording anything."""
    return _counted(ledger(sweep_dir).read_text())


def _counted(text: str) -> tuple[int, int | None]:
    lines = [json.loads(line) for line in text.splitlines() if line.strip()]
    total = lines[0].get("total") if lines and "total" in lines[0] else None
    return sum("status" in line for line in lines), total


def outcome(run_dir: Path, job: JobReturn, started: float) -> tuple[str, float | None]:
    """The job's status and final return, from its result.json: completed, skipped (completed before this
    job), interrupted, failed, diverged, or refused (the job stopped before training: a conflicting or busy
    run directory)."""
    try:
        result = read_json(run_dir / RESULT) if (run_dir / RESULT).is_file() else None
    except RunRecordUnreadable:  # the run refused itself, naming the file
        result = None
    this_attempt = result is not None and datetime.fromisoformat(result["started_at"]).timestamp() >= int(started)
    busy = job.status == JobStatus.FAILED and isinstance(job._return_value, RunDirectoryBusy)
    if result is None or busy or (job.status == JobStatus.FAILED and not this_attempt):
        return "refused", None  # busy: the record is that of the process that holds the run
    status = result["status"] if this_attempt else "skipped"
    return status, result.get("final_return")


def record_skipped(sweep_dir: Path, plans: list) -> None:
    """Jobs the sweeper does not launch (rdr.commands.plan.SKIPPED: completed, or diverged without `retry`): counted as
    skipped in the ledger, so the closing count covers every job of the sweep, and said in one line."""
    for plan in plans:
        record(sweep_dir, {"run_dir": str(plan.run_dir), "status": "skipped", "final_return": None, "wall_s": 0.0})
    counts = Counter(plan.state for plan in plans)
    print(f"not launched: {plural(len(plans), 'job')} already finished ("
          + ", ".join(f"{n} {state}" for state, n in sorted(counts.items())) + ")", flush=True)
    for plan in plans:
        if plan.detail:  # a diverged run: how to train it after all
            print(f"  {shown(plan.run_dir)}: {plan.state}; {plan.detail}", flush=True)


def closing_count(sweep_dir: Path) -> str | None:
    """`sweep finished: N jobs, ...` with a count per status, from the ledger (None without one)."""
    path = ledger(sweep_dir)
    if not path.is_file():
        return None
    jobs = [json.loads(line) for line in path.read_text().splitlines()[1:] if line.strip()]
    counts = Counter(job["status"] for job in jobs)
    return f"sweep finished: {plural(len(jobs), 'job')}, " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))


def print_closing_count(sweep_dir: Path) -> None:
    line = closing_count(sweep_dir)
    if line is not None:
        print(line, flush=True)


def job_line(done: int, total: int | None, status: str, final_return: float | None, wall_s: float,
             run_dir: Path) -> str:
    final = f"final return {final_return:.3f}" if final_return is not None else "final return -"
    return f"[{done}/{total if total is not None else '?'}] {status:<11} {final}  wall {wall_s:.0f}s  {run_dir}"


class SweepProgress(Callback):
    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        self.started = time.time()

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        if config.hydra.mode != RunMode.MULTIRUN:
            return
        wall = time.time() - self.started
        run_dir = Path(config.hydra.runtime.output_dir)
        status, final_return = outcome(run_dir, job_return, self.started)
        entry = {"run_dir": str(run_dir), "status": status, "final_return": final_return, "wall_s": wall}
        done, total = record(Path(config.hydra.sweep.dir), entry)
        print(job_line(done, total, status, final_return, wall, shown(run_dir)), flush=True)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        if OmegaConf.select(config, "hydra.sweeper.dry_run"):
            return  # a dry run starts no ledger: the one there is an earlier sweep's
        print_closing_count(Path(config.hydra.sweep.dir))


def shown(path: Path) -> Path:
    """The run directory relative to the working directory when it lies below it."""
    try:
        return path.relative_to(Path.cwd())
    except ValueError:
        return path
