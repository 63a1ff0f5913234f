"""AntNav: Ant-v5 walking its torso to a fixed goal (spec 6.5).

Follows AntNaviEnv of HeyuanMingong/sllrl: exact initial pose and velocity (no reset noise), the
action clipped to [-1, 1]^8, the reward after the physics step
-||torso_xy - g|| + 0.2 - 0.01 ||a||^2 - 1e-4 sum(clip(cfrc_ext, -1, 1)^2), and termination when
the ant is unhealthy (state not finite or torso z outside [0.2, 1.0]) or its torso is in the
0.01-box around the goal. The 0.2 survive bonus is paid every step, as in the source.
The observation is qpos[2:] and qvel (27-d): the contact forces, which Ant-v5 would append, and
the torso x-y and the goal are not observed (the source observed zeros for the contact forces).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.spaces import Box

from rdr.envs.tasks import TASK_MODES, TaskSource, as_point, check_task_options

GOAL_BOX = 0.01  # half-width of the terminal box around the goal
SURVIVE_REWARD = 0.2
CTRL_COST = 1e-2
CONTACT_COST = 1e-4
FLOOR = 40.0  # half-size of the floor plane in Gymnasium's ant.xml: a goal off it cannot be walked to
BASE_OBS_DIM = 27  # qpos without torso x, y (13) + qvel (14)


class AntNavEnv(AntEnv):
    """Ant whose torso must reach (1, 1) by default; random goals lie on the circle of radius |(1, 1)|.

    `obs_include_rel_goal` appends torso_xy - goal to the observation (off by default: the paper's
    returns fit an agent that does not see where it is). In per_episode mode the goal is appended.
    """

    DEFAULT_GOAL = (1.0, 1.0)
    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {"task_mode": TASK_MODES}

    def __init__(
        self,
        task_mode: str = "fixed",
        task_seed: int | None = None,
        goal: tuple[float, float] | None = None,
        obs_include_rel_goal: bool = False,
        render_mode: str | None = None,
    ):
        check_task_options(task_mode, task_seed, goal=goal)
        if not isinstance(obs_include_rel_goal, bool):
            choices = "choose one of [False, True]"
            raise ValueError(f"obs_include_rel_goal={obs_include_rel_goal!r} is not allowed; {choices}")
        on_floor = ", the floor of ant.xml"
        fixed = as_point("goal", goal, FLOOR, on_floor) if goal is not None else np.array(self.DEFAULT_GOAL)
        self.task = TaskSource(task_mode, fixed, self._sample_goal, task_seed)
        self.obs_include_rel_goal = obs_include_rel_goal
        super().__init__(
            ctrl_cost_weight=CTRL_COST,
            contact_cost_weight=CONTACT_COST,
            contact_force_range=(-1.0, 1.0),
            terminate_when_unhealthy=True,
            healthy_z_range=(0.2, 1.0),
            reset_noise_scale=0.0,
            exclude_current_positions_from_observation=True,
            include_cfrc_ext_in_observation=False,
            render_mode=render_mode,
        )
        # EzPickle re-creates the env from these arguments (the base recorded its own)
        utils.EzPickle.__init__(self, task_mode, task_seed, goal, obs_include_rel_goal, render_mode)
        obs_dim = BASE_OBS_DIM + 2 * obs_include_rel_goal + 2 * self.task.observed
        self.observation_space = Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)

    def _sample_goal(self, rng: np.random.Generator) -> np.ndarray:
        # same distance as the fixed task, so random tasks differ in direction, not difficulty
        angle = rng.uniform(0.0, 2.0 * np.pi)
        return np.linalg.norm(self.DEFAULT_GOAL) * np.array([np.cos(angle), np.sin(angle)])

    @property
    def goal(self) -> np.ndarray:
        return self.task.current

    def reset_model(self) -> np.ndarray:
        self.task.on_reset(self.np_random)
        self.set_state(self.init_qpos, self.init_qvel)
        return self._get_obs()

    def _get_obs(self) -> np.ndarray:
        parts = [super()._get_obs()]
        if self.obs_include_rel_goal:
            parts.append(self.agent_position() - self.goal)
        if self.task.observed:
            parts.append(self.goal)
        return np.concatenate(parts).astype(np.float32)

    def step(self, action: np.ndarray):
        action = np.clip(action, -1.0, 1.0)
        self.do_simulation(action, self.frame_skip)
        dx, dy = self.agent_position() - self.goal
        distance = float(np.hypot(dx, dy))
        reward_ctrl = -float(self.control_cost(action))
        reward_contact = -float(self.contact_cost)
        reward = -distance + SURVIVE_REWARD + reward_ctrl + reward_contact
        terminated = bool(not self.is_healthy or (abs(dx) < GOAL_BOX and abs(dy) < GOAL_BOX))
        if self.render_mode == "human":
            self.render()
        info = {
            "distance": distance,
            "reward_dist": -distance,
            "reward_survive": SURVIVE_REWARD,
            "reward_ctrl": reward_ctrl,
            "reward_contact": reward_contact,
        }
        return self._get_obs(), reward, terminated, False, info

    def agent_position(self) -> np.ndarray:
        return self.data.body("torso").xpos[:2].copy()

    def task_geometry(self) -> dict[str, Any]:
        """Everything needed to draw the task to scale (metres; the torso starts at the origin)."""
        return {
            "start": (0.0, 0.0),
            "goal": tuple(float(v) for v in self.goal),
            "goal_shape": "box",
            "goal_size": GOAL_BOX,
            "obstacles": [],
            "bounds": None,
        }
