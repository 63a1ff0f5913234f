"""Replay buffer on preallocated tensors, sampled with replacement like every reference implementation.

For checkpoints the storage is cut into chunks of CHUNK transitions; a checkpoint writes only the
chunks that changed since the last one, each under a new versioned file name and fsynced, with its
SHA-256 and row count in the manifest, so a checkpoint costs the transitions added since the previous
one, and a crash mid-save leaves the files of the kept checkpoints untouched.

On CUDA, `add` writes into pinned host memory only (see Staging): no CUDA call, so no host synchronisation
per env step; every read of `data` first copies the staged transitions in, so the update always sees them.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from rdr.storage.records import atomic_write_bytes, fsync_directory
from rdr.storage.safeload import load_tensors

CHUNK = 65_536
STAGE = 4096  # transitions a CUDA buffer stages in pinned host memory


@dataclass
class Batch:
    """Transitions shaped [K, B, ...]: K independent minibatches of B transitions (K = 1 for one batch)."""

    obs: Tensor
    act: Tensor
    rew: Tensor
    next_obs: Tensor
    not_done: Tensor  # 0 only on a true termination; time-limit truncation bootstraps


class ReplayBuffer:
    FIELDS = ("obs", "act", "rew", "next_obs", "not_done")

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, device: torch.device,
                 stage: int | None = None) -> None:
        """`stage`: rows of the host staging ring; None = STAGE on CUDA, none (0) on the CPU."""
        self.capacity = capacity
        self.device = device
        self.ptr = 0
        self.size = 0
        shapes = {"obs": (obs_dim,), "act": (act_dim,), "rew": (), "next_obs": (obs_dim,), "not_done": ()}
        self._data = {k: torch.zeros((capacity, *shapes[k]), dtype=torch.float32, device=device) for k in shapes}
        rows = (STAGE if device.type == "cuda" else 0) if stage is None else stage
        self._stage = Staging(self._data, rows) if rows else None
        self._dirty: set[int] = set()  # chunks changed since they were last written
        self._chunks: dict[int, dict] = {}  # chunk -> its file, sha256, bytes and rows in the last save
        self._version = 0
        self._before_save: tuple[int, dict[int, dict], set[int]] = (0, {}, set())

    @property
    def data(self) -> dict[str, Tensor]:
        """The stored transitions by field, [capacity, ...] each, staged ones included."""
        if self._stage is not None:
            self._stage.flush(self.ptr)
        return self._data

    def add(self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, terminated: bool) -> None:
        i = self.ptr
        not_done = 0.0 if terminated else 1.0
        if self._stage is not None:
            self._stage.put(i, (obs, act, float(rew), next_obs, not_done))
        else:
            for key, value in (("obs", obs), ("act", act), ("next_obs", next_obs)):
                self._data[key][i] = torch.as_tensor(value, dtype=torch.float32)
            self._data["rew"][i] = float(rew)
            self._data["not_done"][i] = not_done
        self._dirty.add(i // CHUNK)
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, k: int, batch_size: int) -> Batch:
        """K minibatches drawn uniformly with replacement, as one [K, B] index tensor."""
        idx = torch.randint(0, self.size, (k, batch_size), device=self.device)
        return self.gather(idx)

    def gather(self, idx: Tensor) -> Batch:
        """The transitions at the given slots, shaped like idx."""
        return Batch(**{key: self.data[key][idx] for key in self.FIELDS})

    # ----- checkpoints ---------------------------------------------------------------------------------
    def save(self, directory: Path) -> tuple[dict, list[str]]:
        """Write the changed chunks into `directory`, each fsynced, then the directory; returns the manifest a
        checkpoint must hold (every chunk's file, SHA-256, bytes and rows) and the names written now. If a write
        fails (a full disk), the files written so far are removed and the buffer is as before the call."""
        directory.mkdir(parents=True, exist_ok=True)
        self._before_save = (self._version, dict(self._chunks), set(self._dirty))
        self._version += 1
        written = []
        try:
            for chunk in sorted(self._dirty):
                lo, hi = chunk * CHUNK, min((chunk + 1) * CHUNK, self.size)
                name = f"chunk{chunk:05d}.v{self._version}.pt"
                data = io.BytesIO()
                torch.save({k: v[lo:hi].cpu().clone() for k, v in self.data.items()}, data)
                written.append(name)
                atomic_write_bytes(directory / name, data.getvalue(), sync_directory=False)
                self._chunks[chunk] = {"file": name, "sha256": hashlib.sha256(data.getbuffer()).hexdigest(),
                                       "bytes": data.getbuffer().nbytes, "rows": hi - lo}
            fsync_directory(directory)
        except BaseException:
            self.discard_save(directory, written)
            raise
        self._dirty.clear()
        manifest = {"ptr": self.ptr, "size": self.size, "version": self._version, "chunk_rows": CHUNK,
                    "chunks": {str(c): dict(entry) for c, entry in sorted(self._chunks.items())}}
        return manifest, written

    def discard_save(self, directory: Path, written: list[str]) -> None:
        """Undo the last `save` whose checkpoint was never committed: remove the chunk files it wrote (no checkpoint
        names them) and mark their chunks changed again."""
        for name in written:
            (directory / name).unlink(missing_ok=True)
            (directory / f".{name}.tmp").unlink(missing_ok=True)
        self._version, self._chunks, self._dirty = self._before_save

    def load(self, directory: Path, manifest: dict) -> None:
        """Fill the buffer from the chunks of a verified manifest (rdr.storage.checkpoint.verify checked their
        hashes)."""
        if int(manifest["chunk_rows"]) != CHUNK:
            raise ValueError(f"the checkpoint's replay chunks hold {manifest['chunk_rows']} rows, this code's {CHUNK}")
        self.ptr, self.size, self._version = int(manifest["ptr"]), int(manifest["size"]), int(manifest["version"])
        self._chunks = {int(c): dict(entry) for c, entry in manifest["chunks"].items()}
        for chunk, entry in self._chunks.items():
            part = load_tensors(directory / entry["file"], directory / entry["file"])
            lo = chunk * CHUNK
            for key in self.FIELDS:
                expected = (entry["rows"], *self.data[key].shape[1:])
                if not isinstance(part, dict) or not torch.is_tensor(part.get(key)):
                    raise ValueError(f"{directory / entry['file']}: holds no tensor {key!r}")
                if tuple(part[key].shape) != expected:
                    raise ValueError(f"{directory / entry['file']}: {key} has shape {tuple(part[key].shape)}, "
                                     f"the checkpoint recorded {expected}")
                self.data[key][lo : lo + entry["rows"]] = part[key].to(self.device)
        self._dirty.clear()

    @staticmethod
    def remove_unreferenced(directory: Path, manifests: list[dict]) -> None:
        """Delete chunk files that no kept checkpoint refers to, and temporary files of an interrupted save."""
        keep = {entry["file"] for manifest in manifests for entry in manifest["chunks"].values()}
        for path in directory.glob("*.pt"):
            if path.name not in keep:
                path.unlink()
        for tmp in directory.glob(".*.tmp"):
            tmp.unlink()


class Staging:
    """Transitions on their way into a buffer's device tensors, in a ring of pinned host rows.

    `put` writes a row with numpy (no CUDA call); `flush` copies every pending row in with non_blocking copies,
    which the stream orders before any kernel that reads the buffer afterwards. The ring has two halves:
    before `put` writes into a half again, it flushes what is still pending there and waits for the event
    recorded after the last copy out of it, so a row is never overwritten while a copy may still read it
    (in practice the copy finished half a ring of env steps ago, and the wait returns at once)."""

    def __init__(self, target: dict[str, Tensor], rows: int) -> None:
        if rows < 2 or rows % 2:
            raise ValueError(f"stage={rows}: the staging ring needs an even number of rows >= 2")
        device = next(iter(target.values())).device
        pin = device.type == "cuda"  # pinned memory needs CUDA; a CPU ring (tests) copies synchronously
        self.target, self.rows, self.half = target, rows, rows // 2
        self.host = {k: torch.zeros((rows, *v.shape[1:]), dtype=v.dtype, pin_memory=pin) for k, v in target.items()}
        self.rows_np = [h.numpy() for h in self.host.values()]  # numpy views, in ReplayBuffer.FIELDS order
        self.events = [torch.cuda.Event(), torch.cuda.Event()] if pin else None
        self.waiting = [False, False]  # an event recorded for that half and not yet waited for
        self.written = 0  # rows put, ever
        self.flushed = 0  # rows copied in, ever

    def put(self, slot: int, values: tuple) -> None:
        """Stage the transition for buffer slot `slot` (the buffer's write pointer, before it moves on)."""
        pos = self.written % self.rows
        if pos % self.half == 0:
            if self.written - self.flushed > self.half:  # rows of this half are still pending
                self.flush(slot)
            half = pos // self.half
            if self.events is not None and self.waiting[half]:
                self.events[half].synchronize()
                self.waiting[half] = False
        for view, value in zip(self.rows_np, values):
            view[pos] = value
        self.written += 1

    def flush(self, ptr: int) -> None:
        """Copy the pending rows into the slots before the buffer's write pointer `ptr`."""
        pending = self.written - self.flushed
        if pending == 0:
            return
        capacity = len(next(iter(self.target.values())))
        start, first_slot = self.flushed % self.rows, (ptr - pending) % capacity
        done = 0
        while done < pending:  # in pieces that wrap neither the ring nor the buffer
            src, dst = (start + done) % self.rows, (first_slot + done) % capacity
            n = min(pending - done, self.rows - src, capacity - dst)
            for key, host in self.host.items():
                self.target[key][dst : dst + n].copy_(host[src : src + n], non_blocking=True)
            done += n
        self.flushed = self.written
        if self.events is not None:
            last = (start + pending - 1) % self.rows
            for half in {0, 1} if pending > self.half else {start // self.half, last // self.half}:
                self.events[half].record()
                self.waiting[half] = True
