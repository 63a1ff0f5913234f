"""The run directory: what a run leaves behind, written so that a crash never corrupts it.

result.json  status (rdr.storage.run_record.Status), final return, throughput, config, and the
             provenance of the attempt that wrote it: versions, commit, uncommitted changes, host, SLURM ids;
             written and read only as a rdr.storage.run_record.RunRecord (write_result, read_record)
eval.csv     one row per evaluation
train.csv    losses every `log_every` updates
checkpoint.pt  the whole training state (see rdr/storage/checkpoint.py), with the replay buffer in replay/
checkpoint.prev.pt  the checkpoint before it, kept until the newest one is complete and verified
agent.pt     the trained agent's networks, written when the run completes

Every whole-file write goes to a temporary file that is fsynced, renamed over the old one, and its
directory fsynced, so a reader or a crash (even a power loss) sees the old version or the new one, never
half of either. CSV rows are appended and fsynced row by row; a row torn by a crash is dropped on resume.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import hashlib
import io
import json
import math
import os
import platform
import socket
import subprocess
import sys
from collections.abc import Iterable
from contextlib import contextmanager, suppress
from importlib import metadata
from pathlib import Path
from typing import Any

from hydra.errors import CompactHydraException

from rdr.config.identity import check_same_experiment, comparable
from rdr.storage.run_record import RunRecord, Status, migrated

RESULT = "result.json"
EVAL = "eval.csv"
TRAIN = "train.csv"
CHECKPOINT = "checkpoint.pt"
PREVIOUS_CHECKPOINT = "checkpoint.prev.pt"
AGENT = "agent.pt"
REPLAY = "replay"
HYDRA_DIR = ".hydra"
HYDRA_PENDING = ".hydra_pending"


class RunDirectoryBusy(RuntimeError, CompactHydraException):
    """Another process is running this run right now."""


class RunRecordUnreadable(ValueError, CompactHydraException):
    """result.json exists but cannot be read as a run record (a ValueError, as every damaged file is: NotAsWritten,
    safeload.Unreadable)."""


def withhold_write_from_others() -> None:
    """From now on, what this process and its children create (sweep folders, .submitit folders and their pickles,
    run directories and their files) is writable by its owner only, whatever the umask (002 on clusters whose users
    share a group): a launcher unpickles what a sweep folder holds (hydra_plugins/rdr_slurm/results.py), and a run's
    files are its record. Read permission stays as the umask gives it."""
    os.umask(os.umask(0) | 0o022)


def fsync_directory(path: Path) -> None:
    """Make the names in `path` (a rename into it, a new file) durable; a no-op where the filesystem has none."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as err:
        if err.errno not in (errno.EINVAL, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes, sync_directory: bool = True) -> None:
    """Write `data` to a temporary file, fsync it, rename it over `path`; then fsync the directory, unless the
    caller does that once for several files."""
    tmp = path.with_name(f".{path.name}.tmp")
    write_durably(tmp, data, shown=path)
    os.replace(tmp, path)
    if sync_directory:
        fsync_directory(path.parent)


def write_durably(path: Path, data: bytes, shown: Path | None = None) -> None:
    """Write `data` to `path` and fsync it; if that fails (a full disk), remove what was written, so a failed
    write leaves nothing that keeps the disk full. The error names `shown` (the file the write was for)."""
    try:
        with open(path, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException as err:
        path.unlink(missing_ok=True)
        if isinstance(err, OSError):  # a failed write or fsync names no file
            raise OSError(err.errno, err.strerror, str(shown or path)) from None
        raise


def atomic_write_json(path: Path, payload: dict) -> None:
    atomic_write_bytes(path, (json.dumps(payload, indent=2, default=_json_default) + "\n").encode())


def _json_default(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "item"):  # numpy / torch scalars
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def whole_rows(text: str) -> tuple[list[str] | None, list[list[str]], int]:
    """A CSV log's header, its whole rows in step order, and how many rows were left out as torn by a crash: a last
    line without its line end, a row with the wrong number of fields, a step that is not above the row before."""
    lines = list(csv.reader(io.StringIO(text[: text.rfind("\n") + 1], newline="")))  # whole lines only
    if not lines:
        return None, [], 0
    header, kept = lines[0], []
    for row in lines[1:]:
        try:
            row_step = float(row[0])
        except (ValueError, IndexError):
            continue
        if len(row) == len(header) and math.isfinite(row_step) and (not kept or row_step > float(kept[-1][0])):
            kept.append(row)
    return header, kept, len(lines) - 1 - len(kept) + (bool(text) and not text.endswith("\n"))


def header_of(text: bytes) -> list[str] | None:
    """A CSV log's header; a damaged byte reads as U+FFFD instead of stopping the reader (the log's digests, not
    its decoding, say whether the file is as written)."""
    return next(csv.reader(io.StringIO(text.decode(errors="replace"))), None)


def csv_text(header: list[str], rows: list[list[str]]) -> bytes:
    """The bytes CsvLog writes for these rows (csv's default dialect: \\r\\n line ends, minimal quoting)."""
    out = io.StringIO()
    csv.writer(out).writerows([header, *rows])
    return out.getvalue().encode()


class CsvLog:
    """Appends rows to a CSV whose header is fixed by the first row written. It keeps the bytes the file holds as this
    run wrote them (`text`): a checkpoint carries them, a completed run's record vouches for them, and `repair` puts
    them back if the file was changed under the run."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: list[str] | None = None
        self.text = b""
        if path.exists() and path.stat().st_size > 0:
            self.text = path.read_bytes()
            self.columns = header_of(self.text)

    @property
    def name(self) -> str:
        return self.path.name

    def write(self, row: dict[str, Any]) -> None:
        """Append one row (with the header, if the file is new) and fsync it: a row, once written, survives a
        power loss; a crash mid-append can leave a torn last row, which a resume drops."""
        new_file = self.columns is None
        if new_file:
            self.columns = list(row)
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=self.columns, extrasaction="ignore")
        if new_file:
            writer.writeheader()
        writer.writerow(row)
        data = out.getvalue().encode()
        try:
            with open(self.path, "ab") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        except OSError as err:  # a full disk: a torn row may be left, which a resume drops
            raise OSError(err.errno, err.strerror, str(self.path)) from None
        self.text += data
        if new_file:
            fsync_directory(self.path.parent)

    def trim_after(self, step: int) -> None:
        """Keep the whole rows logged up to `step` (see whole_rows): on resume from a checkpoint that carries no copy of
        the logs (written before checkpoints did), later rows are recomputed."""
        if not self.path.exists():
            return
        header, rows, _ = whole_rows(self.path.read_bytes().decode(errors="replace"))
        if header is None:
            self.remove()
            return
        self.restore(csv_text(header, [row for row in rows if float(row[0]) <= step]))

    def restore(self, text: bytes) -> None:
        """Make the file hold exactly `text` (a checkpoint's copy of the log), written atomically."""
        if not text:
            self.remove()
            return
        atomic_write_bytes(self.path, text)
        self.text = text
        self.columns = header_of(text)

    def repair(self) -> bool:
        """Put back what this run wrote if the file no longer holds it (lost, cut or edited under the run); whether
        it had to."""
        on_disk = self.path.read_bytes() if self.path.exists() else b""
        if on_disk == self.text:
            return False
        self.restore(self.text)
        return True

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)
        self.columns = None
        self.text = b""


def package_versions() -> dict[str, str]:
    names = ("torch", "numpy", "gymnasium", "mujoco", "hydra-core", "omegaconf")
    versions = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


CODE_DIR = Path(__file__).resolve().parent  # git is asked about the code that runs, not the working directory


def _git(repo: Path, *args: str) -> bytes | None:
    """The output of a git command in `repo` (None outside a git checkout, or without git)."""
    try:
        out = subprocess.run(["git", *args], cwd=repo, capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout if out.returncode == 0 else None


def git_commit(repo: Path = CODE_DIR) -> str | None:
    out = _git(repo, "rev-parse", "HEAD")
    return out.decode().strip() or None if out is not None else None


def git_changes(repo: Path = CODE_DIR) -> dict[str, Any]:
    """Whether the code that runs differs from its commit: `git_dirty` (tracked changes or untracked files
    git does not ignore), the sha256 of `git diff HEAD` (tracked changes, staged or not; None when there are
    none) and the untracked files' count. All None outside a git checkout (an installed wheel)."""
    status, diff = _git(repo, "status", "--porcelain"), _git(repo, "diff", "--binary", "HEAD")
    if status is None or diff is None:
        return {"git_dirty": None, "git_diff_sha256": None, "git_untracked": None}
    untracked = sum(line.startswith(b"??") for line in status.splitlines())
    return {"git_dirty": bool(status.strip()), "git_diff_sha256": hashlib.sha256(diff).hexdigest() if diff else None,
            "git_untracked": untracked}


SLURM_IDS = {"job_id": "SLURM_JOB_ID", "array_job_id": "SLURM_ARRAY_JOB_ID", "array_task_id": "SLURM_ARRAY_TASK_ID",
             "restart_count": "SLURM_RESTART_COUNT"}


def provenance() -> dict[str, Any]:
    """Where and from which code this attempt of the run ran (rewritten by every resume or requeue)."""
    slurm = {key: os.environ[var] for key, var in SLURM_IDS.items() if var in os.environ}
    return {"versions": package_versions(), "git_commit": git_commit(), **git_changes(),
            "python": platform.python_version(), "platform": platform.platform(), "hostname": socket.gethostname(),
            "slurm": slurm or None}


_RECORD_REMEDY = ("Restore it from a backup, or move it away: the run then resumes from its checkpoint, which "
                  "carries the run's identity and is verified (a completed run has none left and would be trained "
                  "again).")


RECORD_KEYS = ("status", "algo", "env", "beta", "n_actors", "seed", "steps", "total_steps", "identity")
"""The keys of result.json that some reader needs, in every record (the lifecycle, the dry run, the analysis)."""
COMPLETED_KEYS = ("final_return",)  # and in the record of a completed run


def record_problem(stored: Any) -> str | None:
    """What makes a parsed result.json unusable as a run record (None: nothing)."""
    if not isinstance(stored, dict) or not isinstance(stored.get("identity"), dict):
        return "holds no run identity"
    required = RECORD_KEYS + (COMPLETED_KEYS if stored.get("status") == Status.COMPLETED else ())
    missing = [key for key in required if key not in stored]
    if missing:
        return f"lacks {', '.join(missing)}, which every {stored.get('status', 'run')!s} record holds"
    if stored["status"] not in tuple(Status):
        return f"holds status={stored['status']!r}, none of {', '.join(Status)}"
    final = stored.get("final_return")
    if stored["status"] == Status.COMPLETED and not (final is None or isinstance(final, (int, float))):
        return f"holds final_return={final!r}, not a number"
    return _inconsistency(stored)


SUMMARY_KEYS = {"algo": ("algo", "name"), "env": ("env", "name"), "beta": ("beta",), "seed": ("seed",),
                "n_actors": ("n_actors",), "total_steps": ("budget", "total_steps")}
"""The top-level keys of result.json that repeat a value of its identity (the analysis groups runs by them)."""


# in result.json of a completed run: the digests of the files it vouches for (rdr/storage/digests.py)
FILES_KEY = "files"
FILES_DIGEST_KEY = "files_sha256"  # the SHA-256 of those digests, so a change to them is the record's own damage


def files_digest(files: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(files, sort_keys=True).encode()).hexdigest()


def _inconsistency(stored: dict) -> str | None:
    """Where a record disagrees with itself (a value edited or damaged after it was written): the digests of its
    files against their own digest, a top-level key against the identity, or the stored config against the
    identity it was made from."""
    files, digest = stored.get(FILES_KEY), stored.get(FILES_DIGEST_KEY)
    if digest is not None and (not isinstance(files, dict) or files_digest(files) != digest):
        return "holds digests of its files that were changed after the run wrote them"
    identity = stored["identity"]
    for key, where in SUMMARY_KEYS.items():
        node: Any = identity
        for part in where:
            node = node.get(part) if isinstance(node, dict) else None
        if node is not None and node != stored[key]:
            return f"says {key}={stored[key]!r} where its identity says {node!r}"
    config = stored.get("config")
    if isinstance(config, dict):
        made_from = {**config, **{key: identity[key] for key in ("n_actors", "device_type") if key in identity}}
        if comparable(made_from) != comparable(identity):
            return "holds a config other than the one its identity was made from"
    return None


def read_json(path: Path) -> Any:
    """A result.json parsed, for a reader that needs a key or two of it; every reader reads it here or through
    read_record, so a damaged one (not JSON, not UTF-8) is one refusal naming the file and the remedy."""
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError) as err:  # ValueError: not JSON, or not UTF-8
        raise RunRecordUnreadable(f"{path} cannot be read as a run record ({err}); nothing was changed.\n"
                                  f"{_RECORD_REMEDY}") from None


def read_record(path: Path) -> RunRecord:
    """A result.json as a run record (an older one through the migration step), refused naming the file where it
    lacks a key some reader needs or a part of it is not what this code writes."""
    stored = read_json(path)
    problem = record_problem(stored)
    if problem:
        raise RunRecordUnreadable(f"{path} {problem}; nothing was changed.\n{_RECORD_REMEDY}")
    try:
        return RunRecord.from_json(migrated(stored))
    except (TypeError, AttributeError) as err:  # an attempt or resumed_from that is not an object of its keys
        raise RunRecordUnreadable(f"{path} holds a part that is not as this code writes it ({err}); nothing was "
                                  f"changed.\n{_RECORD_REMEDY}") from None


def run_dirs_under(roots: Iterable[str | os.PathLike]) -> list[Path]:
    """Every directory at or below `roots` that holds result.json, following symbolic links (a run directory, or a
    folder above it, linked to other storage is a run like any other) and each real directory once: where links
    make two paths to one run, the first path in sorted order is kept."""
    found: dict[tuple[int, int], Path] = {}
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        seen: set[tuple[int, int]] = set()
        for folder, subfolders, files in os.walk(root, followlinks=True):
            try:
                info = os.stat(folder)
            except FileNotFoundError:  # removed since it was listed (a launch's .hydra_pending/ moved into place)
                subfolders.clear()
                continue
            if (info.st_dev, info.st_ino) in seen:  # a link back up the tree: do not walk it again
                subfolders.clear()
                continue
            seen.add((info.st_dev, info.st_ino))
            subfolders.sort()
            if RESULT in files:
                found.setdefault((info.st_dev, info.st_ino), Path(folder))
    return sorted(found.values())


def _remove_pending(pending: Path) -> None:
    """Remove the emptied .hydra_pending/, unless a launch of the same run (a second sweep started at once) is writing
    its own files there right now: that launch adopts or discards them itself."""
    try:
        pending.rmdir()
    except FileNotFoundError:
        pass
    except OSError as err:
        if err.errno != errno.ENOTEMPTY:
            raise


class RunDirectory:
    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.result_path = self.path / RESULT
        self.checkpoint_path = self.path / CHECKPOINT
        self.previous_checkpoint_path = self.path / PREVIOUS_CHECKPOINT
        self.agent_path = self.path / AGENT
        self.replay_path = self.path / REPLAY
        self.eval_log = CsvLog(self.path / EVAL)
        self.train_log = CsvLog(self.path / TRAIN)
        self.logs = (self.eval_log, self.train_log)
        """The CSV logs a run writes: what a checkpoint copies and a resume puts back."""

    def read_result(self) -> RunRecord | None:
        return read_record(self.result_path) if self.result_path.exists() else None

    def check_identity(self, identity: dict) -> RunRecord | None:
        """The stored result, after checking that it belongs to the same experiment as `identity`
        (rdr.config.identity.check_same_experiment); None if the directory holds no run yet."""
        stored = self.read_result()
        if stored is not None:
            check_same_experiment(str(self.path), stored.identity, identity)
        return stored

    def adopt_hydra_files(self) -> None:
        """Move the .hydra files Hydra wrote for this launch into place (see conf/config.yaml)."""
        pending = self.path / HYDRA_PENDING
        if not pending.is_dir():
            return
        final = self.path / HYDRA_DIR
        final.mkdir(exist_ok=True)
        for item in pending.iterdir():
            with suppress(FileNotFoundError):  # taken by a launch of the same run at the same moment
                os.replace(item, final / item.name)
        _remove_pending(pending)

    def discard_hydra_files(self) -> None:
        pending = self.path / HYDRA_PENDING
        if pending.is_dir():
            for item in pending.iterdir():
                item.unlink(missing_ok=True)
            _remove_pending(pending)

    def remove_if_refused(self) -> None:
        """After a launch refused before it claimed the directory: drop this launch's pending .hydra files, and
        the directory itself if nothing else is in it but Hydra's job log."""
        self.discard_hydra_files()
        leftovers = list(self.path.iterdir()) if self.path.is_dir() else None
        if leftovers is not None and all(p.is_file() and p.suffix == ".log" for p in leftovers):
            for item in leftovers:
                item.unlink()
            self.path.rmdir()

    def repair_logs(self) -> None:
        """Put eval.csv and train.csv back to the rows this run logged where something changed them under it (a
        checkpoint or the completed record must vouch for what the run wrote), warning of each one put back."""
        for csv_log in self.logs:
            if csv_log.repair():
                print(f"warning: {csv_log.path} was changed while the run ran; rewritten with the rows the run "
                      "logged", file=sys.stderr)

    def remove_checkpoint(self) -> None:
        self.checkpoint_path.unlink(missing_ok=True)
        self.previous_checkpoint_path.unlink(missing_ok=True)
        if self.replay_path.is_dir():
            for item in self.replay_path.iterdir():
                item.unlink()
            self.replay_path.rmdir()

    def write_result(self, record: RunRecord) -> None:
        atomic_write_json(self.result_path, record.to_json())

    @contextmanager
    def lock(self):
        """Hold an exclusive lock for the run's lifetime, so two launches never train into one directory."""
        self.path.mkdir(parents=True, exist_ok=True)
        with open(self.path / ".lock", "a") as handle:  # "a": taking the lock modifies nothing
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RunDirectoryBusy(f"{self.path} is being run by another process right now") from None
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)
