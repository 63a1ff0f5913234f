"""Replay buffer on preallocated tensors, sampled with replacement like every reference implementation.

For checkpoints the storage is cut into chunks of CHUNK transitions; a checkpoint writes only the
chunks that changed since the last one, each under a new versioned file name, so a checkpoint costs
the transitions added since the previous one, and a crash mid-save leaves the last complete
checkpoint's files untouched.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

CHUNK = 65_536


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

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, device: torch.device) -> None:
        self.capacity = capacity
        self.device = device
        self.ptr = 0
        self.size = 0
        shapes = {"obs": (obs_dim,), "act": (act_dim,), "rew": (), "next_obs": (obs_dim,), "not_done": ()}
        self.data = {k: torch.zeros((capacity, *shapes[k]), dtype=torch.float32, device=device) for k in shapes}
        self._dirty: set[int] = set()  # chunks changed since they were last written
        self._chunk_files: dict[int, str] = {}
        self._version = 0

    def add(self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, terminated: bool) -> None:
        i = self.ptr
        for key, value in (("obs", obs), ("act", act), ("next_obs", next_obs)):
            self.data[key][i] = torch.as_tensor(value, dtype=torch.float32)
        self.data["rew"][i] = float(rew)
        self.data["not_done"][i] = 0.0 if terminated else 1.0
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
    def save(self, directory: Path) -> dict:
        """Write the changed chunks into `directory`; returns the manifest a checkpoint must hold."""
        directory.mkdir(parents=True, exist_ok=True)
        self._version += 1
        for chunk in sorted(self._dirty):
            lo, hi = chunk * CHUNK, min((chunk + 1) * CHUNK, self.size)
            name = f"chunk{chunk:05d}.v{self._version}.pt"
            tmp = directory / f".{name}.tmp"
            torch.save({k: v[lo:hi].cpu().clone() for k, v in self.data.items()}, tmp)
            tmp.replace(directory / name)
            self._chunk_files[chunk] = name
            self._dirty.discard(chunk)
        return {"ptr": self.ptr, "size": self.size, "version": self._version, "chunks": dict(self._chunk_files)}

    def load(self, directory: Path, manifest: dict) -> None:
        self.ptr, self.size, self._version = int(manifest["ptr"]), int(manifest["size"]), int(manifest["version"])
        self._chunk_files = {int(c): str(name) for c, name in manifest["chunks"].items()}
        for chunk, name in self._chunk_files.items():
            part = torch.load(directory / name, map_location="cpu", weights_only=True)
            lo = chunk * CHUNK
            for key in self.FIELDS:
                self.data[key][lo : lo + len(part[key])] = part[key].to(self.device)
        self._dirty.clear()

    @staticmethod
    def remove_unreferenced(directory: Path, manifest: dict) -> None:
        """Delete chunk files that the committed checkpoint no longer refers to."""
        keep = set(manifest["chunks"].values())
        for path in directory.glob("*.pt"):
            if path.name not in keep:
                path.unlink()
        for tmp in directory.glob(".*.tmp"):
            tmp.unlink()
