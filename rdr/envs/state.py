"""An environment's whole mid-episode state, so a checkpoint can be taken at any step and resumed exactly.

Covers the tasks of this platform: gymnasium's MuJoCo envs (MuJoCo's full integration state, which
includes the solver's warm start, so the next step is bit-identical), the 2D point-mass tasks (the
position), the navigation tasks' current goal or layout, and the TimeLimit's step count. The RNGs are
saved separately (rdr/storage/checkpoint.py).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.wrappers import TimeLimit

from rdr.envs.nav2d import _PointNavEnv
from rdr.envs.tasks import TaskSource

_FULL = mujoco.mjtState.mjSTATE_INTEGRATION


def _time_limit(env: gym.Env) -> TimeLimit | None:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, TimeLimit):
            return env
        env = env.env
    return None


def _tensor(array: np.ndarray | None) -> torch.Tensor | None:
    return None if array is None else torch.from_numpy(np.array(array, dtype=np.float64))


def env_state(env: gym.Env) -> dict[str, Any]:
    base = env.unwrapped
    limit = _time_limit(env)
    state: dict[str, Any] = {"elapsed_steps": None if limit is None else limit._elapsed_steps}
    if isinstance(base, MujocoEnv):
        full = np.empty(mujoco.mj_stateSize(base.model, _FULL))
        mujoco.mj_getState(base.model, base.data, full, _FULL)
        state["mujoco"] = _tensor(full)
    if isinstance(base, _PointNavEnv):
        state["position"] = _tensor(base.position)
    if isinstance(getattr(base, "task", None), TaskSource):
        state["task"] = _tensor(base.task.snapshot())
    return state


def restore_env_state(env: gym.Env, state: dict[str, Any]) -> None:
    base = env.unwrapped
    limit = _time_limit(env)
    if limit is not None:
        limit._elapsed_steps = state["elapsed_steps"]
    if "mujoco" in state:
        mujoco.mj_setState(base.model, base.data, state["mujoco"].numpy(), _FULL)
        mujoco.mj_forward(base.model, base.data)  # derived quantities (body positions) for the next reward
    if "position" in state:
        base.position = state["position"].numpy()
    if "task" in state:
        base.task.restore(None if state["task"] is None else state["task"].numpy())
