"""Replay buffer on preallocated tensors, sampled with replacement like every reference implementation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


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

    def add(self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, terminated: bool) -> None:
        i = self.ptr
        for key, value in (("obs", obs), ("act", act), ("next_obs", next_obs)):
            self.data[key][i] = torch.as_tensor(value, dtype=torch.float32)
        self.data["rew"][i] = float(rew)
        self.data["not_done"][i] = 0.0 if terminated else 1.0
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, k: int, batch_size: int) -> Batch:
        """K minibatches drawn uniformly with replacement, as one [K, B] index tensor."""
        idx = torch.randint(0, self.size, (k, batch_size), device=self.device)
        return Batch(**{key: self.data[key][idx] for key in self.FIELDS})

    def state_dict(self) -> dict:
        return {"ptr": self.ptr, "size": self.size, **{k: v[: self.size].cpu() for k, v in self.data.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.ptr, self.size = int(state["ptr"]), int(state["size"])
        for key in self.FIELDS:
            self.data[key][: self.size] = state[key].to(self.device)
