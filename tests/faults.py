"""The fault catalogue and the outcome rule that tests/test_faults.py applies to a tiny run.

A fault damages a copy of a run directory (or the run while it trains: a SIGKILL at a write, a full disk); the
copy is then rerun. The rule: the rerun gives the exact result of the undamaged run (eval.csv and train.csv
equal, timing columns aside, the same final return and agent), or it is refused with a message naming a file of
the run, the directory unchanged; and the remedy the message names (retry=restart, restoring a file from a
backup, moving result.json away) then leads to the exact result.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import hashlib
import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from helpers import ROOT, assert_states_equal, compose_config
from hydra.errors import CompactHydraException

import rdr.run.lifecycle as lifecycle
from analysis.runs import load_runs

# 120 steps of TD3 on 2DNav-v1 with checkpoints at steps 40 and 80: a second or two in-process.
MICRO = ["device=cpu", "budget=smoke", "algo=td3", "beta=0", "budget.total_steps=120", "budget.start_steps=40",
         "budget.eval_every=40", "budget.final_window=40", "budget.eval_episodes=1", "budget.checkpoint_every=40",
         "budget.log_every=20", "env.max_episode_steps=20", "algo.hidden=[8]", "algo.batch_size=8",
         "progress=false", "threads=1", "keep_checkpoint=true"]
TIMING = ("wall_time_s", "env_steps_per_s")
WRITES = 13  # durable writes and row appends of one micro run (counted by patching both)
SIGNALS = {"sigkill": signal.SIGKILL, "sigterm": signal.SIGTERM, "stale_lock": signal.SIGKILL}
STORAGE = ("disk_full", "tracker_disk_full", "read_only")
KINDS = ("truncate", "bitflip", "delete", "foreign", "torn_row", *STORAGE, *SIGNALS, "submitit")


def micro(*overrides: str):
    return compose_config(*MICRO, *overrides)


def killed_copy(whole: Path, path: Path) -> Path:
    """The run as a kill after its step-80 checkpoint leaves it: no agent.pt, result.json still running."""
    shutil.copytree(whole, path, symlinks=True)
    (path / "agent.pt").unlink()
    record = json.loads((path / "result.json").read_text())
    record.update(status="running", final_return=None, finished_at=None)
    record.pop("files", None)
    record.pop("files_sha256", None)
    (path / "result.json").write_text(json.dumps(record, indent=2))
    return path


def run_files(path: Path) -> list[Path]:
    """Every file of a run directory (the lock aside), in a fixed order."""
    return sorted(p for p in path.rglob("*") if p.is_file() and p.name != ".lock")


def snapshot(path: Path) -> dict[str, str]:
    return {p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in run_files(path)}


def logs_without_timing(path: Path) -> dict[str, pd.DataFrame]:
    return {name: pd.read_csv(path / name).drop(columns=list(TIMING), errors="ignore")
            for name in ("eval.csv", "train.csv")}


def exact(path: Path, whole: Path) -> str | None:
    """Why the run at `path` is not the undamaged run's result (None: it is)."""
    try:
        record = json.loads((path / "result.json").read_text())
        if record.get("status") != "completed":
            return f"status {record.get('status')}"
        reference = json.loads((whole / "result.json").read_text())
        if record["final_return"] != reference["final_return"]:
            return f"final_return {record['final_return']} != {reference['final_return']}"
        for name, frame in logs_without_timing(path).items():
            if not frame.equals(logs_without_timing(whole)[name]):
                return f"{name} differs"
        assert_states_equal(*(torch.load(p / "agent.pt", weights_only=True) for p in (path, whole)))
        runset = load_runs([path])
        if runset.skipped or [r.final_return for r in runset.runs] != [reference["final_return"]]:
            return f"analysis: {runset.skipped or [r.final_return for r in runset.runs]}"
    except (Exception, AssertionError) as err:  # anything unreadable or unequal is not exact
        return f"{type(err).__name__}: {err}"
    return None


@dataclass
class Rerun:
    refused: str | None  # the message of a clean refusal
    stderr: str
    crashed: str | None = None  # any other exception: always a failure


def rerun(path: Path, *overrides: str) -> Rerun:
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            lifecycle.run(micro(*overrides), path)
    except CompactHydraException as refusal:
        return Rerun(str(refusal), err.getvalue())
    except Exception as other:
        return Rerun(None, err.getvalue(), f"{type(other).__name__}: {other}")
    return Rerun(None, err.getvalue())


# ----- the faults -----------------------------------------------------------------------------------------
def damage(kind: str, path: Path, rng: random.Random, foreign: Path) -> str:
    """Apply one file fault to the run at `path`; returns what was done."""
    files = [p for p in run_files(path) if not p.name.startswith(".hydra")]
    target = rng.choice([p for p in files if p.suffix == ".csv"] if kind == "torn_row" else files)
    name = target.relative_to(path).as_posix()
    data = target.read_bytes()
    if kind == "truncate":
        cut = rng.randrange(len(data)) if data else 0
        target.write_bytes(data[:cut])
        return f"truncate {name} at {cut}/{len(data)}"
    if kind == "bitflip":
        at, bit = rng.randrange(len(data)), rng.randrange(8)
        target.write_bytes(data[:at] + bytes([data[at] ^ (1 << bit)]) + data[at + 1:])
        return f"bitflip {name} byte {at} bit {bit}"
    if kind == "delete":
        target.unlink()
        return f"delete {name}"
    if kind == "foreign":
        other = foreign / name
        if other.is_file():
            shutil.copyfile(other, target)
            return f"foreign {name} (of seed 1)"
        target.unlink()
        return f"foreign {name}: seed 1 has none, deleted"
    if kind == "torn_row":
        lines = data.splitlines(keepends=True)
        row = lines[rng.randrange(1, len(lines))] if len(lines) > 1 else b"1,2"
        target.write_bytes(data + row[: rng.randrange(1, max(len(row) - 1, 2))])
        return f"torn row appended to {name}"
    raise ValueError(kind)


class _Filling:
    """A file opened for writing whose write() fails once `full()` says the disk is full (nothing of it written)."""

    def __init__(self, file: Any, full: Any) -> None:
        self._file, self._full = file, full

    def write(self, data: Any) -> int:
        if self._full():
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._file.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._file, name)

    def __iter__(self) -> Any:
        return iter(self._file)

    def __enter__(self) -> _Filling:
        return self

    def __exit__(self, *exc: object) -> None:
        self._file.close()


@contextlib.contextmanager
def full_disk_from(call: float):
    """Every os.fsync and every write to a file opened for writing fails with ENOSPC from the `call`-th of them on,
    as on a disk that filled up (and stays full); yields the count of those calls so far (a list of one)."""
    calls, real_fsync, real_open = [0], os.fsync, builtins.open

    def full() -> bool:
        calls[0] += 1
        return calls[0] >= call

    def fsync(fd: int) -> None:
        if full():
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    def opening(file: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        opened = real_open(file, mode, *args, **kwargs)
        return _Filling(opened, full) if set(mode) & set("wax+") else opened

    with _patched([(os, "fsync", fsync), (builtins, "open", opening), (io, "open", opening)]):
        yield calls


@contextlib.contextmanager
def _patched(replacements: list[tuple[Any, str, Any]]):
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in replacements]
    for owner, name, value in replacements:
        setattr(owner, name, value)
    try:
        yield
    finally:
        for owner, name, value in saved:
            setattr(owner, name, value)


@contextlib.contextmanager
def read_only(directory: Path):
    """As if `directory` were on read-only storage: opening a file below it for writing, and creating, renaming or
    removing anything below it, fail with EROFS (what a read-only mount gives; root is not stopped by modes)."""
    top = directory.resolve()
    real_open, real = builtins.open, {name: getattr(os, name) for name in ("replace", "rename", "unlink", "remove",
                                                                           "mkdir", "rmdir")}

    def below(path: Any) -> bool:
        return isinstance(path, (str, os.PathLike)) and Path(os.path.abspath(path)).resolve().is_relative_to(top)

    def refuse(path: Any) -> None:
        if below(path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    def opening(file: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        if set(mode) & set("wax+"):
            refuse(file)
        return real_open(file, mode, *args, **kwargs)

    def guarded(name: str) -> Any:
        def call(path: Any, *args: Any, **kwargs: Any) -> Any:
            refuse(path)
            for other in args[:1]:  # the target of a rename
                refuse(other)
            return real[name](path, *args, **kwargs)
        return call

    with _patched([(builtins, "open", opening), (io, "open", opening),
                   *[(os, name, guarded(name)) for name in real]]):
        yield


KILLER = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from helpers import compose_config
import rdr.run.lifecycle as lifecycle
import rdr.storage.records as records
calls = [0]
real_write, real_append = records.write_durably, records.CsvLog.write
def due():
    calls[0] += 1
    return calls[0] == {at}
def write_durably(path, data, shown=None):
    if due():
        if {signum} == signal.SIGKILL:  # half the file written, then killed
            with open(path, "wb") as f:
                f.write(data[: len(data) // 2])
        os.kill(os.getpid(), {signum})  # SIGTERM: the run's handler notes it, and the write goes on
    real_write(path, data, shown)
def append(self, row):
    if due():
        os.kill(os.getpid(), {signum})
    real_append(self, row)
records.write_durably, records.CsvLog.write = write_durably, append
lifecycle.run(compose_config(*{micro!r}), {path!r})
"""


def signal_at(path: Path, write: int, signum: int = signal.SIGKILL) -> int:
    """Train the micro run into `path` in a subprocess that sends itself `signum` at its `write`-th durable write or
    row append (SIGKILL: a durable write killed with half its bytes written); the subprocess's exit status."""
    script = KILLER.format(tests=str(ROOT / "tests"), at=write, micro=MICRO, path=str(path), signum=int(signum))
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    return done.returncode


@dataclass(frozen=True)
class Runs:
    """The reference runs, computed once: the micro run completed, as killed after its last checkpoint, and the
    same two of seed 1 (the source of foreign files)."""

    whole: Path
    killed: Path
    foreign: Path
    foreign_killed: Path


def reference_runs(root: Path) -> Runs:
    with contextlib.redirect_stdout(io.StringIO()):
        lifecycle.run(micro(), root / "whole")
        lifecycle.run(micro("seed=1"), root / "foreign")
    return Runs(root / "whole", killed_copy(root / "whole", root / "killed"), root / "foreign",
                killed_copy(root / "foreign", root / "foreign_killed"))


# ----- one fault, judged ----------------------------------------------------------------------------------
@dataclass
class Outcome:
    kind: str
    what: str
    verdict: str  # exact, refused (then exact after the remedy), or failure
    detail: str = ""


def leftovers(path: Path) -> list[str]:
    """Temporary files, and replay chunks that no checkpoint names: what a failed save must not leave behind."""
    from rdr.storage import checkpoint

    named: set[str] = set()
    for name in ("checkpoint.pt", "checkpoint.prev.pt", "checkpoint.rejected.pt"):
        if (path / name).is_file():
            with contextlib.suppress(Exception):  # a damaged checkpoint names nothing
                named |= {c["file"] for c in checkpoint.read(path / name)[0]["replay"]["chunks"].values()}
    found = [p.name for p in run_files(path) if p.name.endswith(".tmp")]
    return found + [p.name for p in sorted((path / "replay").glob("*.pt")) if p.name not in named]


def remedy(path: Path, message: str, backup: Path) -> tuple[str, ...]:
    """Do what a refusal says, as its reader would: restore the files it names from the backup (when it says so and
    a backup has them), move result.json away, or rerun with retry=restart. The overrides of the rerun."""
    named = [p for p in run_files(backup) if str(path / p.relative_to(backup)) in message]
    if "from a backup" in message and named:
        for source in named:
            target = path / source.relative_to(backup)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)
        return ()
    named_here = [p for p in run_files(path) if str(p) in message]
    if "move it away" in message.lower() and named_here:  # result.json, or a checkpoint of another run
        named_here[0].rename(path.parent / f"{path.name}.{named_here[0].name}.moved")
        return ()
    if "retry=restart" in message:
        return ("retry=restart",)
    if "move" in message and str(path) in message:  # move the run directory away and train it again
        shutil.rmtree(path)
        return ()
    raise AssertionError(f"no remedy found in: {message}")


def loaders_refuse(path: Path) -> bool:
    """Whether the loaders of what the analysis does not read, agent.pt (rdr-render) and the trajectory files,
    refuse the damaged one with a message naming it."""
    from analysis.trajectories import load_run
    from rdr.setup.loading import load_agent
    from rdr.storage.digests import NotAsWritten
    from rdr.storage.safeload import Unreadable

    for load in (load_agent, load_run):
        try:
            with contextlib.redirect_stderr(io.StringIO()):
                load(path)
        except (NotAsWritten, Unreadable, FileNotFoundError) as err:
            if str(path) in str(err):
                return True
    return False


def judge(kind: str, path: Path, backup: Path, whole: Path, first: Rerun, before: dict[str, str] | None) -> Outcome:
    """Apply the rule to the first rerun after a fault (`before`: the directory's files before it, where a refusal
    must leave them unchanged)."""
    if first.crashed:
        return Outcome(kind, "", "failure", f"crashed: {first.crashed}")
    message = first.refused
    if message is None:
        why_not = exact(path, whole)
        if why_not is None:
            return Outcome(kind, "", "exact")
        warned = [line for line in first.stderr.splitlines() if line.startswith("warning:") and str(path) in line]
        runset = load_runs([path]) if (path / "result.json").is_file() else None
        left_out = runset is not None and runset.skipped and not runset.runs
        if not (warned and (left_out or loaders_refuse(path))):
            return Outcome(kind, "", "failure", f"not exact ({why_not}), and no refusal naming a file: "
                           f"{first.stderr[-500:]}")
        message = "\n".join(warned)  # a completed run skipped with its damage named; analysis leaves it out
    elif str(path) not in message:
        return Outcome(kind, "", "failure", f"a refusal that names no file of the run: {message}")
    elif before is not None and snapshot(path) != before:
        return Outcome(kind, "", "failure", f"a refusal that changed the directory: {message}")
    try:
        extra = remedy(path, message, backup)
    except AssertionError as err:
        return Outcome(kind, "", "failure", str(err))
    second = rerun(path, *extra)
    why_not = exact(path, whole) if second.refused is None and second.crashed is None else \
        f"the remedy was refused again: {second.refused or second.crashed}"
    if why_not:
        return Outcome(kind, "", "failure", f"after the remedy ({extra or 'as told'}): {why_not}; first: {message}")
    return Outcome(kind, "", "refused", message.splitlines()[0][:160])


def one_fault(kind: str, rng: random.Random, work: Path, runs: Runs) -> Outcome:
    """One fault of `kind`, at a random place, on a copy of the completed run or of the killed one, then judged."""
    path = work / "run"
    if kind in SIGNALS:
        return signal_fault(kind, rng, path, runs)
    if kind in STORAGE:
        return storage_fault(kind, rng, path, runs)
    if kind == "submitit":
        return pickle_fault(rng, work, runs)
    base = rng.choice([runs.whole, runs.killed])
    shutil.copytree(base, path)
    what = damage(kind, path, rng, runs.foreign if base is runs.whole else runs.foreign_killed)
    what += f" ({'completed' if base is runs.whole else 'killed'} run)"
    before = snapshot(path)
    crashed = readers_crash(path, runs)
    outcome = Outcome(kind, what, "failure", crashed) if crashed else \
        judge(kind, path, base, runs.whole, rerun(path), before)
    outcome.what = what
    return outcome


def signal_fault(kind: str, rng: random.Random, path: Path, runs: Runs) -> Outcome:
    """SIGKILL or SIGTERM at a random write of a run in a subprocess; the rerun in place must be exact. After SIGTERM
    the run must have recorded itself interrupted (or completed); after a SIGKILL its lock must not hold."""
    at = rng.randint(1, WRITES)
    signum = SIGNALS[kind]
    code = signal_at(path, at, signum)
    what = f"{signal.Signals(signum).name} at write {at}" + (f" (exit {code})" if code != -signum else "")
    if not path.exists():
        return Outcome(kind, what, "exact", "stopped before it wrote anything")
    status = json.loads((path / "result.json").read_text())["status"] if (path / "result.json").is_file() else None
    if code == 128 + signal.SIGTERM and status not in ("interrupted", "completed"):
        return Outcome(kind, what, "failure", f"stopped by SIGTERM, but result.json says {status}")
    if kind == "stale_lock":
        from rdr.commands import plan

        if plan.is_busy(path):
            return Outcome(kind, what, "failure", "the lock of the killed process still holds")
    outcome = judge(kind, path, runs.killed, runs.whole, rerun(path), None)
    outcome.what = what
    return outcome


def storage_fault(kind: str, rng: random.Random, path: Path, runs: Runs) -> Outcome:
    """A full disk from a random write or fsync on (with TensorBoard writing too, for tracker_disk_full), or a
    read-only run directory, during a rerun; then the rerun in place once the storage is back. The first rerun must
    be exact, or refused with the storage message, leaving nothing of a failed write behind."""
    base = rng.choice([runs.whole, runs.killed]) if kind == "read_only" else runs.killed
    shutil.copytree(base, path)
    overrides: tuple[str, ...] = ()
    if kind == "read_only":
        fault, what = read_only(path), f"read-only run directory ({'completed' if base is runs.whole else 'killed'})"
    else:
        at = rng.randint(1, 60 if kind == "tracker_disk_full" else 30)
        fault, what = full_disk_from(at), f"disk full from write or fsync {at}"
        if kind == "tracker_disk_full":
            overrides, what = ("logger=tensorboard",), what + " with logger=tensorboard"
    before = snapshot(path)
    with fault:
        first = rerun(path, *overrides)
    left = leftovers(path)
    if left:
        return Outcome(kind, what, "failure", f"left behind: {left}")
    if first.refused is not None:
        if "Free space" not in first.refused or str(path) not in first.refused:
            return Outcome(kind, what, "failure", f"not the storage message: {first.refused}")
        if kind == "read_only" and snapshot(path) != before:
            return Outcome(kind, what, "failure", "a read-only directory changed")
    outcome = judge(kind, path, base, runs.whole, first, None) if first.refused is None else \
        judge(kind, path, base, runs.whole, rerun(path), None)  # the storage is back: the rerun in place
    if first.refused is not None and outcome.verdict == "exact":
        outcome.verdict, outcome.detail = "refused", first.refused.splitlines()[0][:160]
    outcome.what = what
    return outcome


def readers_crash(path: Path, runs: Runs) -> str | None:
    """Whether a reader that changes nothing, the dry run's decision and `python -m analysis status` and `summary`,
    fails on the damaged run other than with a refusal (what crashed; None: none did)."""
    from hydra.errors import CompactHydraException

    from analysis.cli import main as analysis_main
    from rdr.commands import plan
    from rdr.storage.records import RunDirectory

    identity = json.loads((runs.whole / "result.json").read_text())["identity"]
    try:
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            with contextlib.suppress(CompactHydraException):  # a refusal naming the file: the dry run's message
                plan.job_state(RunDirectory(path), identity)
            for command in ("status", "summary"):
                if analysis_main([command, str(path)]) not in (0, 1):
                    return f"analysis {command} ended other than 0 or 1"
    except Exception as err:
        return f"a reader crashed: {type(err).__name__}: {err}"
    return None


def pickle_fault(rng: random.Random, work: Path, runs: Runs) -> Outcome:
    """The .submitit result pickle of a finished job (as hydra-submitit-launcher writes it), cut, bit-flipped,
    replaced by another job's, or made writable by the group, then read as the SLURM launcher reads it: the same
    JobReturn (status and overrides, what the sweep takes from it), or a refusal naming the file."""
    import stat

    from hydra.core.utils import JobReturn, JobStatus
    from submitit.core.utils import cloudpickle_dump
    from submitit.slurm.slurm import SlurmJob

    from hydra_plugins.rdr_slurm.results import ResultRefused, job_result

    folder = work / ".submitit" / "7"
    folder.mkdir(parents=True)
    jobs = {}
    for seed in (0, 1):
        ret = JobReturn(overrides=[*MICRO, f"seed={seed}"], cfg=micro(f"seed={seed}"), status=JobStatus.COMPLETED)
        ret.return_value = json.loads((runs.whole / "result.json").read_text())["final_return"]
        cloudpickle_dump(("success", ret), folder / f"7_{seed}_0_result.pkl")
        jobs[seed] = SlurmJob(folder, f"7_{seed}")
    target = jobs[0].paths.result_pickle
    how = rng.choice(("truncate", "bitflip", "foreign", "writable"))
    data = target.read_bytes()
    if how == "truncate":
        target.write_bytes(data[: rng.randrange(len(data))])
    elif how == "bitflip":
        at = rng.randrange(len(data))
        target.write_bytes(data[:at] + bytes([data[at] ^ (1 << rng.randrange(8))]) + data[at + 1:])
    elif how == "foreign":
        shutil.copyfile(jobs[1].paths.result_pickle, target)
    else:
        place = rng.choice((target, folder, folder.parent))
        place.chmod(place.stat().st_mode | stat.S_IWGRP)
    what = f"{how} .submitit result pickle"
    try:
        with contextlib.redirect_stderr(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # submitit's "EOFError on file ..., trying again"
            ret = job_result(jobs[0], [*MICRO, "seed=0"])
    except ResultRefused as refusal:
        if str(target) not in str(refusal):
            return Outcome("submitit", what, "failure", f"a refusal that names no file: {refusal}")
        if how == "writable":  # the remedy it names: remove the write permission, and the result loads
            place.chmod(place.stat().st_mode & ~stat.S_IWGRP)
            if job_result(jobs[0], [*MICRO, "seed=0"]).overrides != [*MICRO, "seed=0"]:
                return Outcome("submitit", what, "failure", "the remedy did not give the job's result")
        return Outcome("submitit", what, "refused", str(refusal)[:160])
    except Exception as err:
        return Outcome("submitit", what, "failure", f"crashed: {type(err).__name__}: {err}")
    if how == "writable" or ret.status != JobStatus.COMPLETED or ret.overrides != [*MICRO, "seed=0"]:
        return Outcome("submitit", what, "failure", f"loaded: {ret.status} {ret.overrides}")
    return Outcome("submitit", what, "exact")


def soak(seed: int, count: int, work: Path, runs: Runs) -> list[Outcome]:
    """`count` faults drawn with `seed`, each on a fresh copy under `work`."""
    rng, outcomes = random.Random(seed), []
    for i in range(count):
        kind = rng.choice(KINDS)
        place = work / f"fault{seed}_{i}"
        place.mkdir()
        outcomes.append(one_fault(kind, rng, place, runs))
        last = outcomes[-1]
        print(f"{i + 1}/{count} {last.verdict}: {last.kind}: {last.what} {last.detail[:300]}", flush=True)
    return outcomes


def table(outcomes: list[Outcome]) -> str:
    """faults tried, exact, refused and failures, per kind and in all."""
    lines = ["| fault | tried | exact | refused | failure |", "|---|---|---|---|---|"]
    for kind in (*KINDS, "all"):
        group = [o for o in outcomes if kind in ("all", o.kind)]
        counts = [sum(o.verdict == v for o in group) for v in ("exact", "refused", "failure")]
        lines.append(f"| {kind} | {len(group)} | " + " | ".join(map(str, counts)) + " |")
    return "\n".join(lines)
