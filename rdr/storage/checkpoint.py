"""Saving, verifying and restoring the whole training state, so a resumed run continues as if never stopped.

Everything a resume reads is verified here, before any state is touched. A run directory holds

    checkpoint.pt       the newest checkpoint
    checkpoint.prev.pt  the one before it, kept until the newest is complete and verified
    replay/             the replay chunks they name (chunkNNNNN.vK.pt: written once, never changed)

A checkpoint file is one line `RDR-CHECKPOINT 2 sha256=<hash of the rest>`, one line of JSON (the step,
the run's identity and its hash, the replay manifest: every chunk's file, SHA-256, byte and row count, and
the digests of eval.csv and train.csv as they stood at the step), then the training state as torch.save wrote
it, a copy of those two logs included. The state holds tensors, numbers, strings, bytes and containers only and
is read with torch.load(weights_only=True) (rdr/storage/safeload.py), which cannot run code from a tampered file.

A checkpoint is used only once its state has been restored into the run's agent and buffer: a file that
verifies but cannot be restored (a chunk that does not decode, shapes that changed under the same identity)
is rejected like a damaged one, and the previous checkpoint is tried.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import random
import warnings
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from hydra.errors import CompactHydraException

from rdr.config.identity import RunDirectoryConflict, comparable, conflict, identity_sha256
from rdr.messages.wording import plural
from rdr.storage.buffer import ReplayBuffer
from rdr.storage.digests import file_sha256, log_digest, log_prefix_problems
from rdr.storage.records import RunDirectory, RunRecordUnreadable, atomic_write_bytes, fsync_directory, write_durably
from rdr.storage.safeload import Unreadable, load_tensors

MAGIC = b"RDR-CHECKPOINT 2 sha256="
FORMAT = 2
REJECTED = "checkpoint.rejected.pt"


def rng_states(device: torch.device) -> dict[str, Any]:
    """The host RNGs and, for a CUDA run, its own device's generator: never the other GPUs' (a job requeued
    onto a node with fewer GPUs could not restore them), and never CUDA's on a CPU run (that would
    initialise CUDA on a GPU host)."""
    legacy = np.random.get_state(legacy=False)
    legacy["state"]["key"] = torch.from_numpy(legacy["state"]["key"].astype(np.int64))
    return {"python": random.getstate(), "numpy": legacy, "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None}


def restore_rng_states(state: dict[str, Any], device: torch.device) -> None:
    """Restore what rng_states saved; the CUDA state goes into the run's device, whatever its index was."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    legacy = dict(state["numpy"])
    legacy["state"] = {**legacy["state"], "key": legacy["state"]["key"].numpy().astype(np.uint32)}
    np.random.set_state(legacy)
    torch.set_rng_state(state["torch"])
    if device.type != "cuda":
        return
    cuda = state["cuda"]
    if isinstance(cuda, list):
        cuda = _own_state(cuda, device)
    if cuda is not None:
        torch.cuda.set_rng_state(cuda, device)


def _own_state(states: list[torch.Tensor], device: torch.device) -> torch.Tensor | None:
    """From a checkpoint written before rng_states took the device (one state per visible GPU): the state
    of the run's own device index, if the checkpoint has one."""
    index = torch.cuda.current_device() if device.index is None else device.index
    if index < len(states):
        return states[index]
    warnings.warn(f"the checkpoint holds {plural(len(states), 'CUDA RNG state')}, none for cuda:{index}: the CUDA "
                  f"random stream continues from the seed, so the resumed run is not exact", stacklevel=3)
    return None


def env_rng_state(env: gym.Env) -> dict[str, Any]:
    return {"env": env.unwrapped.np_random.bit_generator.state,
            "action_space": env.action_space.np_random.bit_generator.state}


def restore_env_rng_state(env: gym.Env, state: dict[str, Any]) -> None:
    env.unwrapped.np_random.bit_generator.state = state["env"]
    env.action_space.np_random.bit_generator.state = state["action_space"]


def save(path: Path, state: dict[str, Any]) -> None:
    """A plain torch file, written atomically (agent.pt)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, buffer.getvalue())


# ----- the checkpoint format ---------------------------------------------------------------------------
class CheckpointRejected(RuntimeError, CompactHydraException):
    """No checkpoint of the run passed verification; nothing was changed."""


class Damaged(Exception):
    """A checkpoint file, or a replay chunk it names, is not what was written (the reason is the message)."""


class RestoreFailed(Exception):
    """A checkpoint that verified could not be restored into the run's agent and buffer (the cause is chained)."""


@dataclass
class Verified:
    """A checkpoint that passed verification: its file, header (step, identity, replay manifest) and state."""

    path: Path
    header: dict
    state: dict | None  # None where only the files were checked (verify(..., load_state=False))
    rejected: list[str] = field(default_factory=list)  # newer checkpoints that failed, with the reason
    restored: Any = None  # what find's `restore` made of it (the lifecycle: the restored trainer)

    @property
    def step(self) -> int:
        return int(self.header["step"])


def encode(header: dict, state: dict[str, Any]) -> bytes:
    """The bytes of a checkpoint file: the hash line, the JSON header line, the torch payload."""
    payload = io.BytesIO()
    torch.save(state, payload)
    body = json.dumps(header, sort_keys=True).encode() + b"\n" + payload.getvalue()
    return MAGIC + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def read(path: Path) -> tuple[dict, bytes]:
    """The header and the torch payload of a checkpoint file, after checking its content hash."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise Damaged(f"cannot be read: {err.strerror}") from None
    first, _, body = data.partition(b"\n")
    if not first.startswith(MAGIC):
        found = "a checkpoint of an earlier version of the platform, without hashes" if data[:2] == b"PK" else (
            f"{len(data)} bytes starting {data[:24]!r}")
        raise Damaged(f"expected a file starting {MAGIC.decode()}..., found {found}")
    expected = first[len(MAGIC):].decode(errors="replace")
    found = hashlib.sha256(body).hexdigest()
    if found != expected:
        raise Damaged(f"content hash mismatch: expected sha256 {expected[:16]}..., found {found[:16]}... "
                      f"({len(data)} bytes): the file was changed or cut short after it was written")
    line, _, payload = body.partition(b"\n")
    return json.loads(line), payload


def peek_step(path: Path) -> int:
    """The env step a checkpoint resumes from, read from its header line without hashing the file or loading
    its tensors (a resume verifies it), so a sweep's dry run can look at hundreds of checkpoints cheaply."""
    with open(path, "rb") as f:
        first, line = f.readline(), f.readline()
    if not first.startswith(MAGIC):
        raise Damaged(f"{path} is not a checkpoint of this platform's format {FORMAT}")
    return int(json.loads(line)["step"])


def check_replay(replay_dir: Path, manifest: dict, hashed: Collection[str] | None = None) -> None:
    """The chunks the manifest names cover its transitions with the recorded rows, and are on disk with the
    recorded size and (for every chunk, or only the files in `hashed`) the recorded SHA-256."""
    size, rows_per_chunk = int(manifest["size"]), int(manifest["chunk_rows"])
    needed = {c: min(rows_per_chunk, size - c * rows_per_chunk) for c in range(math.ceil(size / rows_per_chunk))}
    chunks = {int(c): entry for c, entry in manifest["chunks"].items()}
    if sorted(chunks) != sorted(needed):
        raise Damaged(f"names replay chunks {sorted(chunks)}, but its {size} transitions need {sorted(needed)}")
    for c, entry in sorted(chunks.items()):
        path = replay_dir / entry["file"]
        if entry["rows"] != needed[c]:
            raise Damaged(f"records {entry['rows']} rows for {path}, but its {size} transitions need {needed[c]}")
        if not path.is_file():
            raise Damaged(f"names the replay chunk {path}, which is missing")
        if path.stat().st_size != entry["bytes"]:
            raise Damaged(f"names the replay chunk {path}: expected {entry['bytes']} bytes ({entry['rows']} rows), "
                          f"found {path.stat().st_size}")
        if hashed is None or entry["file"] in hashed:
            found = file_sha256(path)
            if found != entry["sha256"]:
                raise Damaged(f"names the replay chunk {path}: content hash mismatch, expected sha256 "
                              f"{entry['sha256'][:16]}..., found {found[:16]}...")


def non_finite(value: Any, name: str) -> list[str]:
    """The names of the floating-point tensors in a nested state that hold NaN or inf."""
    if isinstance(value, dict):
        return [bad for key, item in value.items() for bad in non_finite(item, f"{name}.{key}")]
    if isinstance(value, (list, tuple)):
        return [bad for i, item in enumerate(value) for bad in non_finite(item, f"{name}[{i}]")]
    if torch.is_tensor(value) and value.is_floating_point() and not torch.isfinite(value).all():
        return [name]
    return []


def verify(path: Path, replay_dir: Path, identity: dict, load_state: bool = True,
           hashed: Collection[str] | None = None) -> Verified:
    """Check one checkpoint file and the replay chunks it names; raise Damaged with the reason, or
    RunDirectoryConflict if it belongs to another experiment. With `load_state` the training state is
    decoded and its parameters and optimiser states checked finite."""
    header, payload = read(path)
    if header.get("format") != FORMAT:
        raise Damaged(f"expected checkpoint format {FORMAT}, found {header.get('format')!r}")
    stored = comparable(header["identity"])  # keys made runtime-only since it was written
    if header["identity_sha256"] != identity_sha256(identity) and stored != identity:
        raise conflict(f"{path} is a checkpoint of", stored, identity,
                                "Move it away (the run then resumes from its other checkpoint, or starts at step 0) "
                                "or back into the run directory it came from.")
    check_replay(replay_dir, header["replay"], hashed)
    state = None
    if load_state:
        try:
            state = load_tensors(payload, "its training state")
        except Unreadable as err:  # the hash matched, so this is a file this code cannot read (another torch?)
            raise Damaged(str(err)) from None
        bad = non_finite(state["agent"], "agent")
        if bad:
            raise Damaged(f"{bad[0]} holds NaN or inf: a checkpoint is only written with finite parameters and "
                          "optimiser states, so the file was damaged")
    return Verified(path, header, state)


def find(run_dir: RunDirectory, identity: dict, restore: Callable[[Verified], Any] | None = None) -> Verified | None:
    """The newest checkpoint of the run that passes verification and, with `restore`, that `restore(found)` takes
    (it raises RestoreFailed for a checkpoint this code cannot restore; what it returns is `found.restored`); None
    if the run has none. Raises CheckpointRejected, naming every file and what was wrong with it, if none does."""
    rejected, unrestorable = [], False
    for path in (run_dir.checkpoint_path, run_dir.previous_checkpoint_path):
        if not path.exists():
            continue
        try:
            found = verify(path, run_dir.replay_path, identity)
            found.restored = restore(found) if restore is not None else None
        except Damaged as err:
            rejected.append(f"{path}: {err}")
            continue
        except RestoreFailed as err:
            rejected.append(f"{path}: verified, but cannot be restored into this code's agent and replay buffer "
                            f"({_cause(err)})")
            unrestorable = True
            continue
        found.rejected = rejected
        return found
    if not rejected:
        return None
    remedy = ("The code differs from the one that wrote them in the shapes of the run's state, under the same "
              "identity: rerun with the code that wrote them (result.json's git_commit), or " if unrestorable else
              "Restore these files from a backup, or ")
    raise CheckpointRejected(
        f"no checkpoint of {run_dir.path} passed verification; nothing was changed.\n  " + "\n  ".join(rejected)
        + f"\n{remedy}rerun with retry=restart to discard them and start this run again from step 0.")


def _cause(err: RestoreFailed) -> str:
    """The first two lines of what made a restore fail (torch names the mismatched parameter on the second)."""
    cause = err.__cause__ or err
    lines = [line.strip() for line in str(cause).strip().splitlines() if line.strip()][:2]
    return f"{type(cause).__name__}: {' '.join(lines)[:400]}"


def logs_of(state: dict) -> dict[str, bytes] | None:
    """The copy of eval.csv and train.csv a checkpoint's state carries (as text: torch's safe loader refuses empty
    bytes); None for a checkpoint written before checkpoints carried one."""
    logs = state.get("logs")
    return None if logs is None else {name: text.encode() for name, text in logs.items()}


def set_aside_rejected(run_dir: RunDirectory, found: Verified) -> None:
    """After a resume from checkpoint.prev.pt: move the rejected checkpoint.pt to checkpoint.rejected.pt, so
    the next save keeps the good previous checkpoint instead of rotating the rejected one into its place.
    It is kept, not deleted, for inspection (and in case the rejection was this code's fault)."""
    if found.path != run_dir.checkpoint_path and run_dir.checkpoint_path.exists():
        os.replace(run_dir.checkpoint_path, run_dir.path / REJECTED)
        fsync_directory(run_dir.path)


def quick_check(run_dir: RunDirectory) -> list[str]:
    """What is wrong with the run's checkpoint files, against the identity in its result.json, checked without
    reading the replay chunks' contents (their presence and sizes only): one line per damaged or foreign file.
    For `python -m analysis status`; a resume checks the chunks' hashes too."""
    if not any(p.exists() for p in (run_dir.checkpoint_path, run_dir.previous_checkpoint_path)):
        return []
    try:
        stored = run_dir.read_result()
    except RunRecordUnreadable as err:
        return [f"{str(err).splitlines()[0]}: its checkpoint cannot be checked against it"]
    usable, problems = first_usable(run_dir, stored.identity if stored is not None else {})
    if usable is not None:  # the logs the resume would restore from it
        problems += [f"{line} (a resume restores it from {usable.path.name})"
                     for line in log_prefix_problems(run_dir.path, usable.header.get("logs", {}), usable.step)]
    return problems


def first_usable(run_dir: RunDirectory, identity: dict) -> tuple[Verified | None, list[str]]:
    """The checkpoint a resume would start from, checked cheaply (its file's hash and identity, the chunks' presence
    and sizes; not their hashes, nor the state), and one line per newer file that fails, with why."""
    problems = []
    for path in (run_dir.checkpoint_path, run_dir.previous_checkpoint_path):
        if not path.exists():
            continue
        try:
            return verify(path, run_dir.replay_path, identity, load_state=False, hashed=()), problems
        except (Damaged, RunDirectoryConflict) as err:
            problems.append(f"{path}: {str(err).splitlines()[0]}")
    return None, problems


def _good_manifest(path: Path, replay_dir: Path, identity: dict) -> dict | None:
    """The replay manifest of a checkpoint file on disk that still checks out (files, not chunk contents)."""
    if not path.exists():
        return None
    try:
        return verify(path, replay_dir, identity, load_state=False, hashed=()).header["replay"]
    except (Damaged, RunDirectoryConflict):
        return None


def write(run_dir: RunDirectory, buffer: ReplayBuffer, state: dict[str, Any], identity: dict, step: int) -> None:
    """Write a checkpoint, durably, keeping the previous good one.

    The changed replay chunks and the new file are written and fsynced, then read back and verified; only
    then does the current checkpoint.pt (if it checks out) become checkpoint.prev.pt and the new file
    checkpoint.pt. Chunks that neither names are deleted last. A crash at any point leaves at least one
    good checkpoint that `find` picks up."""
    manifest, written = buffer.save(run_dir.replay_path)  # on failure it removes what it wrote
    logs = {name: log_digest(text.encode()) for name, text in state.get("logs", {}).items()}
    header = {"format": FORMAT, "step": step, "identity_sha256": identity_sha256(identity), "identity": identity,
              "replay": manifest, "logs": logs}
    tmp = run_dir.path / f".{run_dir.checkpoint_path.name}.tmp"
    try:
        write_durably(tmp, encode(header, state))
        try:
            verify(tmp, run_dir.replay_path, identity, load_state=False, hashed=written)
        except Damaged as err:
            raise OSError(f"the checkpoint just written does not verify: {tmp}: {err}") from None
    except BaseException:  # a full disk, say: leave nothing that keeps it full, nor chunks no checkpoint names
        tmp.unlink(missing_ok=True)
        buffer.discard_save(run_dir.replay_path, written)
        raise
    current = _good_manifest(run_dir.checkpoint_path, run_dir.replay_path, identity)
    if current is not None:
        os.replace(run_dir.checkpoint_path, run_dir.previous_checkpoint_path)
    os.replace(tmp, run_dir.checkpoint_path)
    fsync_directory(run_dir.path)
    previous = current or _good_manifest(run_dir.previous_checkpoint_path, run_dir.replay_path, identity)
    ReplayBuffer.remove_unreferenced(run_dir.replay_path, [m for m in (manifest, previous) if m is not None])


def read_agent(path: Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    """The agent's state in a checkpoint file, after checking the file's content hash (for rdr.setup.loading)."""
    try:
        _, payload = read(path)
        return load_tensors(payload, path, device)["agent"]
    except (Damaged, Unreadable, KeyError) as err:
        raise CheckpointRejected(f"{path}: {err}") from None
