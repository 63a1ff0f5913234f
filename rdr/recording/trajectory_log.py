"""Where each actor goes: every actor's deterministic trajectory, and the evaluation policy's, as positions.

`record_trajectories` runs, from the task's start state and from `n_perturbed` seeded perturbations of
it, one episode per policy: each of the N actors acting alone and deterministically, and the evaluation
policy (`agent.eval_act`). All (start, policy) episodes advance in lockstep on their own env instances,
so one `actor_outputs` call (of `agent.diagnostics`) per step serves every actor at every start. It builds
its envs with `make_eval_env` and draws its noise from its own generators: the training and evaluation envs
and the global RNGs are never touched. `save_trajectories` writes the result as a small .npz (no pickles);
docs/behaviour.md describes the format.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from rdr.algos import Agent, Diagnostics
from rdr.envs import agent_position
from rdr.envs.nav2d import _PointNavEnv
from rdr.storage.digests import read_npz
from rdr.storage.records import atomic_write_bytes

FORMAT_VERSION = 1
DIRECTORY = "trajectories"  # below the run directory: trajectories/step<STEP>.npz
EVAL_LABEL = "evaluation policy"


@dataclass(frozen=True)
class Perturbation:
    """Uniform noise U(-s, s) added to a start state, per coordinate.

    position: on the 2D point's (x, y), or on MuJoCo's qpos; velocity: on qvel (MuJoCo only);
    joints: only the first `joints` entries of qpos and qvel (None: all)."""

    position: float
    velocity: float = 0.0
    joints: int | None = None


# The scales are the reset noise gymnasium gives each MuJoCo task (or its base env, where the navigation
# task turns reset noise off), so a perturbed start is one the task could plausibly have begun from.
PERTURBATIONS: dict[str, Perturbation] = {
    "RDR/Nav2D-v1": Perturbation(0.05),
    "RDR/Nav2D-v2": Perturbation(0.05),
    "RDR/ReacherNav-v0": Perturbation(0.1, 0.005, joints=2),  # Reacher-v5's; the target's slides stay put
    "RDR/AntNav-v0": Perturbation(0.1, 0.1),  # Ant-v5's reset_noise_scale
    "HalfCheetah-v5": Perturbation(0.1, 0.1),
    "Hopper-v5": Perturbation(5e-3, 5e-3),
    "Walker2d-v5": Perturbation(5e-3, 5e-3),
    "Humanoid-v5": Perturbation(1e-2, 1e-2),
}


def supported(env_id: str) -> bool:
    """Trajectories are defined for the platform's tasks: they need a position and a start perturbation."""
    return env_id in PERTURBATIONS


def trajectory_file(run_dir: str | Path, step: int) -> Path:
    return Path(run_dir) / DIRECTORY / f"step{step}.npz"


def perturbation_for(env_id: str) -> Perturbation:
    try:
        return PERTURBATIONS[env_id]
    except KeyError:
        raise ValueError(f"no start perturbation is defined for {env_id!r}; known: {sorted(PERTURBATIONS)}") from None


def perturb(env: gym.Env, rng: np.random.Generator) -> np.ndarray:
    """Add the task's start noise to the env's current (just reset) state; returns the new observation."""
    base, p = env.unwrapped, perturbation_for(env.spec.id)
    if isinstance(base, _PointNavEnv):
        discs = np.asarray(base.task_geometry()["obstacles"], dtype=np.float64).reshape(-1, 3)
        while True:  # a start inside a disc could never move; draw again
            start = base.position + rng.uniform(-p.position, p.position, size=2)
            if not (np.linalg.norm(start - discs[:, :2], axis=1) <= discs[:, 2]).any():
                break
        base.position = start
        return base._obs()
    if isinstance(base, MujocoEnv):
        qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
        k = p.joints
        qpos[:k] += rng.uniform(-p.position, p.position, size=qpos[:k].shape)
        qvel[:k] += rng.uniform(-p.velocity, p.velocity, size=qvel[:k].shape)
        base.set_state(qpos, qvel)  # runs mj_forward, so body positions are current
        return base._get_obs()
    raise ValueError(f"cannot perturb the start of {type(base).__name__}")


def task_geometry(env: gym.Env) -> dict | None:
    """The navigation task's goal, obstacles and bounds; None for locomotion (no goal to draw)."""
    base = env.unwrapped
    return base.task_geometry() if hasattr(base, "task_geometry") else None


def _horizon(env: gym.Env, max_steps: int | None) -> int:
    limit = env.spec.max_episode_steps if env.spec is not None else None
    if max_steps is None and limit is None:
        raise ValueError("the env has no TimeLimit; give max_steps")
    return min(s for s in (max_steps, limit) if s is not None)


def record_trajectories(agent: Agent, make_eval_env: Callable[[], gym.Env], n_perturbed: int = 3, seed: int = 0,
                        max_steps: int | None = None, step: int = 0) -> dict[str, np.ndarray]:
    """One deterministic episode per (start, policy); policies are the N actors, then the evaluation policy.

    Start 0 is the state `reset(seed=seed)` gives; start k >= 1 adds noise drawn from
    default_rng([seed, k]), identical for every policy, so start k does not depend on n_perturbed.
    Episodes end at termination, truncation or `max_steps` (None: the env's TimeLimit).
    """
    if n_perturbed < 0:
        raise ValueError(f"n_perturbed={n_perturbed}: must be >= 0")
    n_actors = agent.n_actors
    n_starts, n_policies = 1 + n_perturbed, n_actors + 1
    envs = [[make_eval_env() for _ in range(n_policies)] for _ in range(n_starts)]
    try:
        first = envs[0][0]
        horizon = _horizon(first, max_steps)
        obs = np.stack([np.stack([_start(env, seed, s) for env in row]) for s, row in enumerate(envs)])
        dim = agent_position(first).shape[0]
        positions = np.full((n_starts, n_policies, horizon + 1, dim), np.nan)
        positions[:, :, 0] = [[agent_position(env) for env in row] for row in envs]
        lengths = np.zeros((n_starts, n_policies), dtype=np.int64)
        returns = np.zeros((n_starts, n_policies))
        terminated = np.zeros((n_starts, n_policies), dtype=bool)
        running = np.ones((n_starts, n_policies), dtype=bool)
        for t in range(1, horizon + 1):
            if not running.any():
                break
            actions = _actor_actions(agent.diagnostics, obs[:, :n_actors])
            for s, p in zip(*np.nonzero(running)):
                action = actions[s, p] if p < n_actors else agent.eval_act(obs[s, p])
                obs[s, p], reward, term, trunc, _ = envs[s][p].step(action)
                positions[s, p, t] = agent_position(envs[s][p])
                lengths[s, p], returns[s, p] = t, returns[s, p] + float(reward)
                terminated[s, p] = term
                running[s, p] = not (term or trunc)
        geometry = task_geometry(first)
        env_id = first.spec.id
    finally:
        for row in envs:
            for env in row:
                env.close()
    labels = [f"actor {i + 1}" for i in range(n_actors)] + [EVAL_LABEL]
    return {"format": np.array(FORMAT_VERSION), "positions": positions, "lengths": lengths, "returns": returns,
            "terminated": terminated, "labels": np.array(labels), "geometry": np.array(json.dumps(geometry)),
            "env_id": np.array(env_id), "step": np.array(step), "seed": np.array(seed),
            "perturbation": np.array(json.dumps(asdict(perturbation_for(env_id))))}


def _start(env: gym.Env, seed: int, index: int) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    return obs if index == 0 else perturb(env, np.random.default_rng([seed, index]))


def _actor_actions(actors: Diagnostics, obs: np.ndarray) -> np.ndarray:
    """Actor i's deterministic action at its own env's observation: obs [S, N, O] -> [S, N, A].

    One forward pass of all actors on all S*N observations; actor i's outputs on the others' states are
    discarded (cheaper than N small passes)."""
    n_starts, n_actors = obs.shape[:2]
    flat = torch.as_tensor(obs.reshape(n_starts * n_actors, -1), dtype=torch.float32, device=actors.device)
    with torch.no_grad():
        actions, _ = actors.actor_outputs(flat)  # [N, S*N, A]
    actions = actions.reshape(n_actors, n_starts, n_actors, -1).diagonal(dim1=0, dim2=2)  # [S, A, N]
    return actions.permute(0, 2, 1).cpu().numpy()


def save_trajectories(path: str | Path, data: dict[str, np.ndarray]) -> Path:
    """Write `data` as a compressed .npz, atomically (a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **data)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def load_trajectories(path: str | Path) -> dict[str, np.ndarray]:
    """A trajectory file's arrays, checked as every loaded artifact is (rdr.storage.digests.read_npz)."""
    data = read_npz(Path(path))
    if int(data["format"]) != FORMAT_VERSION:
        raise ValueError(f"{path}: trajectory format {int(data['format'])}, this code reads {FORMAT_VERSION}")
    return data
