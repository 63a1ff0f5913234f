"""2DNav-v1 and 2DNav-v2: a point mass displaced by its action toward a goal (spec 6.2 and 6.3).

Both follow Navigation2DEnvV1/V2 of the lifelong-RL code family (HeyuanMingong/sllrl, llirl,
irl_cs): p <- p + clip(a, -0.1, 0.1); reward after the move -||p - g|| - 0.01 ||a||^2; terminal
when |p_x - g_x| < 0.01 and |p_y - g_y| < 0.01. The position is kept in float64 (the source uses
float32) and observed as float32.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from rdr.envs.tasks import TASK_MODES, TaskSource, as_point, check_choices, check_task_options

MAX_STEP = 0.1  # action bound: the largest displacement per step along each axis
GOAL_BOX = 0.01  # half-width of the terminal box around the goal
CTRL_COST = 0.01


class _PointNavEnv(gym.Env[np.ndarray, np.ndarray]):
    """The dynamics, reward and termination common to both versions."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    START: ClassVar[tuple[float, float]]
    BOUND: ClassVar[float | None]  # the position is clipped to [-BOUND, BOUND]^2 when set
    TASK_DIM: ClassVar[int]  # length of the task vector, appended to the obs in per_episode mode

    def __init__(self, task: TaskSource, obstacle_penalty: float = 0.0, start: np.ndarray | None = None):
        self.task = task
        self.obstacle_penalty = float(obstacle_penalty)
        self.start = np.array(self.START if start is None else start, dtype=np.float64)
        obs_dim = 2 + self.TASK_DIM * task.observed
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-MAX_STEP, MAX_STEP, shape=(2,), dtype=np.float32)
        self._pos = self.start.copy()

    @property
    def goal(self) -> np.ndarray:
        raise NotImplementedError

    def obstacles(self) -> np.ndarray:
        """Discs as rows (cx, cy, r); a move ending inside one (distance <= r) is rejected."""
        return np.zeros((0, 3))

    def _obs(self) -> np.ndarray:
        parts = [self._pos, self.task.current] if self.task.observed else [self._pos]
        return np.concatenate(parts).astype(np.float32)

    @property
    def position(self) -> np.ndarray:
        return self._pos.copy()

    @position.setter
    def position(self, value: np.ndarray) -> None:
        """Set where the point is (checkpoint restore, perturbed starts)."""
        self._pos = np.asarray(value, dtype=np.float64).copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.task.on_reset(self.np_random)
        self._pos = self.start.copy()
        return self._obs(), {}

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=np.float64), -MAX_STEP, MAX_STEP)
        target = self._pos + action
        if self.BOUND is not None:
            target = np.clip(target, -self.BOUND, self.BOUND)
        discs = self.obstacles()
        rejected = bool((np.linalg.norm(target - discs[:, :2], axis=1) <= discs[:, 2]).any())
        if not rejected:
            self._pos = target
        dx, dy = self._pos - self.goal
        distance = float(np.hypot(dx, dy))
        reward = -distance - CTRL_COST * float(np.square(action).sum()) - self.obstacle_penalty * rejected
        terminated = bool(abs(dx) < GOAL_BOX and abs(dy) < GOAL_BOX)
        return self._obs(), reward, terminated, False, {"distance": distance, "rejected": rejected}

    def agent_position(self) -> np.ndarray:
        return self._pos.copy()

    def task_geometry(self) -> dict[str, Any]:
        """Everything needed to draw the task to scale (positions in the env's units)."""
        bounds = None if self.BOUND is None else ((-self.BOUND, self.BOUND), (-self.BOUND, self.BOUND))
        return {
            "start": tuple(float(v) for v in self.start),
            "goal": tuple(float(v) for v in self.goal),
            "goal_shape": "box",
            "goal_size": GOAL_BOX,
            "obstacles": [tuple(float(v) for v in row) for row in self.obstacles()],
            "bounds": bounds,
        }


class Nav2DEnv(_PointNavEnv):
    """2DNav-v1: start (0, 0), goal (0.25, 0.25), position clipped to [-2, 2]^2 (as in sllrl).

    Random tasks (per_seed, per_episode): goal ~ U[-0.5, 0.5]^2, the lifelong sequences' range.
    `start` moves the start point (in no source; conf/env/nav2d_v1_far.yaml uses it).
    """

    START = (0.0, 0.0)
    BOUND = 2.0
    TASK_DIM = 2
    DEFAULT_GOAL = (0.25, 0.25)
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"task_mode": TASK_MODES}

    def __init__(
        self,
        task_mode: str = "fixed",
        task_seed: int | None = None,
        goal: tuple[float, float] | None = None,
        start: tuple[float, float] | None = None,
    ):
        check_task_options(task_mode, task_seed, goal=goal)
        box = ", the box the position is clipped to"
        fixed = as_point("goal", goal, self.BOUND, box) if goal is not None else np.array(self.DEFAULT_GOAL)
        start_point = as_point("start", start, self.BOUND, box) if start is not None else None
        super().__init__(TaskSource(task_mode, fixed, self._sample_goal, task_seed), start=start_point)

    @staticmethod
    def _sample_goal(rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-0.5, 0.5, size=2)

    @property
    def goal(self) -> np.ndarray:
        return self.task.current


RADII = np.array([0.1, 0.15, 0.2])
LAYOUTS: dict[str, tuple[tuple[float, float], ...]] = {
    # irl_cs's documented v2 task; the last two discs block the straight diagonal
    "irl_cs": ((-0.3, 0.2), (0.25, 0.25), (0.1, -0.1)),
    # the class default of the source: all three at the origin, i.e. one disc of radius 0.2
    "default": ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)),
}
CLEARANCE = 0.05  # random layouts keep start and goal at least r + CLEARANCE from every centre


class Nav2DObstacleEnv(_PointNavEnv):
    """2DNav-v2: start (-0.5, -0.5), goal (0.5, 0.5), three discs of radii 0.1, 0.15, 0.2.

    The task is the six centre coordinates. Random layouts draw them from U[-0.5, 0.5]^6 and
    reject layouts that put the start or the goal within r + 0.05 of a centre. No position clip.
    `obstacle_penalty` is subtracted from the reward of a rejected move (irl_cs: 0.1; default 0).
    """

    START = (-0.5, -0.5)
    BOUND = None
    TASK_DIM = 6
    GOAL = (0.5, 0.5)
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"task_mode": TASK_MODES, "layout": tuple(LAYOUTS)}

    def __init__(
        self,
        task_mode: str = "fixed",
        task_seed: int | None = None,
        layout: str | None = None,
        obstacle_penalty: float = 0.0,
    ):
        check_choices(self.CHOICES, {"task_mode": task_mode, "layout": layout})
        check_task_options(task_mode, task_seed, layout=layout)
        if not isinstance(obstacle_penalty, (int, float)) or not obstacle_penalty >= 0:
            raise ValueError(f"obstacle_penalty={obstacle_penalty!r} is not allowed; give a number >= 0")
        fixed = np.ravel(LAYOUTS[layout or "irl_cs"])
        super().__init__(TaskSource(task_mode, fixed, self._sample_layout, task_seed), obstacle_penalty)

    def _sample_layout(self, rng: np.random.Generator) -> np.ndarray:
        while True:
            centres = rng.uniform(-0.5, 0.5, size=(len(RADII), 2))
            gaps = [np.linalg.norm(centres - point, axis=1) - RADII for point in (self.START, self.GOAL)]
            if np.min(gaps) >= CLEARANCE:
                return centres.ravel()

    @property
    def goal(self) -> np.ndarray:
        return np.array(self.GOAL)

    def obstacles(self) -> np.ndarray:
        return np.column_stack([self.task.current.reshape(-1, 2), RADII])
