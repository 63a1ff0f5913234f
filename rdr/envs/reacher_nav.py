"""ReacherNav (the paper's "ReacherPos"): Reacher-v5 reaching one fixed target (spec 6.4).

Follows ReacherPosEnv of HeyuanMingong/sllrl: the arm starts exactly at q = 0 with zero velocity
(no reset noise), the action is clipped to [-1, 1]^2, the reward after the physics step is
-||fingertip - target|| - 1e-4 ||a||^2, and the episode terminates when that distance is below
1e-3. The observation is Reacher-v5's 10-d vector (gym v2 had an 11th, always-zero z entry),
which already contains the target, so random tasks need no extra observation entries.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv
from gymnasium.spaces import Box

from rdr.envs.tasks import TASK_MODES, TaskSource, as_point, check_task_options

CTRL_COST = 1e-4
GOAL_RADIUS = 1e-3  # terminal when the fingertip is this close to the target
REACH = 0.21  # link lengths 0.1 + 0.11: the fingertip starts at (REACH, 0)
TARGET_DISC = 0.2  # random targets: uniform in this disc around the arm base (as in Reacher-v5)
START_CLEARANCE = 0.02  # ... at least this far from the initial fingertip
ARENA = 0.3  # half-width of the square drawn around the arena in reacher.xml


class ReacherNavEnv(ReacherEnv):
    """Two-link arm moving its fingertip to a target; fixed target (0.1, 0.1) by default."""

    DEFAULT_GOAL = (0.1, 0.1)
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"task_mode": TASK_MODES}

    def __init__(
        self,
        task_mode: str = "fixed",
        task_seed: int | None = None,
        goal: tuple[float, float] | None = None,
        render_mode: str | None = None,
    ):
        check_task_options(task_mode, task_seed, goal=goal)
        fixed = as_point("goal", goal) if goal is not None else np.array(self.DEFAULT_GOAL)
        if np.linalg.norm(fixed) > REACH:
            raise ValueError(f"goal={goal!r} is not allowed; the arm reaches only ||goal|| <= {REACH}")
        self.task = TaskSource(task_mode, fixed, self._sample_goal, task_seed)
        super().__init__(render_mode=render_mode)
        # EzPickle re-creates the env from these arguments (the base recorded its own)
        utils.EzPickle.__init__(self, task_mode, task_seed, goal, render_mode)
        self.observation_space = Box(-np.inf, np.inf, shape=(10,), dtype=np.float32)

    @staticmethod
    def _sample_goal(rng: np.random.Generator) -> np.ndarray:
        start = np.array([REACH, 0.0])
        while True:
            goal = rng.uniform(-TARGET_DISC, TARGET_DISC, size=2)
            if np.linalg.norm(goal) < TARGET_DISC and np.linalg.norm(goal - start) >= START_CLEARANCE:
                return goal

    @property
    def goal(self) -> np.ndarray:
        return self.task.current

    def reset_model(self) -> np.ndarray:
        qpos = self.init_qpos.copy()  # arm joints at 0; the target slides hold its x, y
        qpos[-2:] = self.task.on_reset(self.np_random)
        self.set_state(qpos, np.zeros_like(self.init_qvel))
        return self._get_obs()

    def _get_obs(self) -> np.ndarray:
        return super()._get_obs().astype(np.float32)

    def step(self, action: np.ndarray):
        action = np.clip(action, -1.0, 1.0)
        self.do_simulation(action, self.frame_skip)
        distance = float(np.linalg.norm(self.get_body_com("fingertip") - self.get_body_com("target")))
        reward_ctrl = -CTRL_COST * float(np.square(action).sum())
        if self.render_mode == "human":
            self.render()
        info = {"distance": distance, "reward_dist": -distance, "reward_ctrl": reward_ctrl}
        return self._get_obs(), -distance + reward_ctrl, distance < GOAL_RADIUS, False, info

    def agent_position(self) -> np.ndarray:
        return self.data.body("fingertip").xpos[:2].copy()

    def task_geometry(self) -> dict[str, Any]:
        """Everything needed to draw the task to scale (metres; the arm base is the origin)."""
        return {
            "start": (REACH, 0.0),
            "goal": tuple(float(v) for v in self.goal),
            "goal_shape": "disc",
            "goal_size": GOAL_RADIUS,
            "obstacles": [],
            "bounds": ((-ARENA, ARENA), (-ARENA, ARENA)),
            "reach": REACH,
        }
