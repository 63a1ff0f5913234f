"""The eight tasks of the RDR paper as gymnasium environments, and how the platform builds them.

Importing this package registers the four navigation tasks under RDR/... ids. The MuJoCo
locomotion tasks are gymnasium's own -v5 ids (the paper used -v2 through mujoco-py).
"""

from __future__ import annotations

import inspect
import sys
import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator

from rdr.envs.tasks import TASK_MODES, check_choices
from rdr.messages.wording import did_you_mean

__all__ = [
    "DEFAULT_HORIZON",
    "ENV_IDS",
    "LOCOMOTION_IDS",
    "NAVIGATION_IDS",
    "TASK_MODES",
    "agent_position",
    "make_env",
    "validate_env",
]

DEFAULT_HORIZON = 1000  # spec 6.6: sllrl's registry value for all three of its navigation ids

_NAV_ENTRY_POINTS = {
    "RDR/Nav2D-v1": "rdr.envs.nav2d:Nav2DEnv",
    "RDR/Nav2D-v2": "rdr.envs.nav2d:Nav2DObstacleEnv",
    "RDR/ReacherNav-v0": "rdr.envs.reacher_nav:ReacherNavEnv",
    "RDR/AntNav-v0": "rdr.envs.ant_nav:AntNavEnv",
}
NAVIGATION_IDS: tuple[str, ...] = tuple(_NAV_ENTRY_POINTS)
LOCOMOTION_IDS: tuple[str, ...] = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Humanoid-v5")
ENV_IDS: tuple[str, ...] = LOCOMOTION_IDS + NAVIGATION_IDS

for _env_id, _entry_point in _NAV_ENTRY_POINTS.items():
    if _env_id not in gym.registry:  # importing twice must not re-register (gymnasium warns)
        gym.register(_env_id, entry_point=_entry_point, max_episode_steps=DEFAULT_HORIZON)


# MuJoCo deprecates the compiler attribute settotalmass, which gymnasium's half_cheetah.xml still sets: the asset is
# gymnasium's, and rescaling its masses by hand could change the model the paper's task is. MuJoCo prints the warning
# at every load and appends it to ./MUJOCO_LOG.TXT; this drops exactly that warning and prints any other as MuJoCo
# would (to stderr, without the log file).
_SETTOTALMASS = "compiler attribute 'settotalmass' is deprecated"


def _mujoco_warning(message: str) -> None:
    if not message.startswith(_SETTOTALMASS):
        print(f"WARNING: {message}", file=sys.stderr)


def _quiet_settotalmass() -> None:
    import mujoco  # here, not at the top: importing rdr.envs loads no simulator

    if mujoco.get_mju_user_warning() is not _mujoco_warning:
        mujoco.set_mju_user_warning(_mujoco_warning)


def _env_creator(env_id: str) -> Any:
    entry_point = gym.spec(env_id).entry_point
    return load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point


def _constructor_kwargs(creator: Any) -> set[str] | None:
    """Keyword names the creator accepts, following **kwargs up the base classes; None: any."""
    if isinstance(creator, type):
        inits = [c.__dict__["__init__"] for c in creator.__mro__ if "__init__" in c.__dict__]
    else:
        inits = [creator]
    names: set[str] = set()
    for init in inits:
        params = inspect.signature(init).parameters.values()
        names |= {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            return names - {"self"}
    return None


def validate_env(env_id: str, task_mode: str | None = None, kwargs: Mapping[str, Any] | None = None) -> None:
    """Raise ValueError if make_env(env_id, seed, task_mode=task_mode, **kwargs) would be invalid.

    Checks the id, whether the task takes a task_mode, the option names and enumerated values.
    Numeric option values (a goal, a penalty) are checked by the env's constructor.
    """
    kwargs = dict(kwargs or {})
    if env_id not in gym.registry:
        raise ValueError(f"unknown env id {env_id!r}; the paper's tasks are {list(ENV_IDS)}")
    if "task_mode" in kwargs:
        raise ValueError(f"task_mode={kwargs['task_mode']!r} goes in the task_mode argument, not in kwargs")
    creator = _env_creator(env_id)
    accepted = _constructor_kwargs(creator)
    takes_task_mode = accepted is not None and "task_mode" in accepted
    if task_mode is not None and not takes_task_mode:
        raise ValueError(f"task_mode={task_mode!r} is not allowed for {env_id}, which has one task; use None")
    if accepted is not None:
        options = sorted(accepted - {"task_mode"})
        for key, value in kwargs.items():
            if key not in options:
                raise ValueError(f"{key}={value!r} is not an option of {env_id}{did_you_mean(key, options)} "
                                 f"(its options: {', '.join(options)})")
    check_choices(getattr(creator, "CHOICES", {}), {**kwargs, "task_mode": task_mode})


def make_env(
    env_id: str,
    seed: int,
    max_episode_steps: int | None = None,
    task_mode: str | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Build, seed and reset one env.

    max_episode_steps: the TimeLimit horizon (truncated=True at it); None keeps the registry's
    (1000 for all eight tasks). task_mode: for the navigation tasks (None = their default,
    'fixed'); must be None for the locomotion tasks. The env is reset once with `seed` and its
    action_space seeded with `seed`; later reset() calls without a seed continue that stream.
    """
    validate_env(env_id, task_mode, kwargs)
    if max_episode_steps is not None and (
        isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, int) or max_episode_steps < 1
    ):
        raise ValueError(f"max_episode_steps={max_episode_steps!r} is not allowed; give an int >= 1 or None")
    if task_mode is not None:
        kwargs["task_mode"] = task_mode
    _quiet_settotalmass()
    with warnings.catch_warnings():
        # gymnasium reads Nav2D-v1 and Nav2D-v2 as two versions of one env and calls v1 out of date;
        # they are two different tasks of the paper
        warnings.filterwarnings("ignore", message=".*Nav2D-v1 is out of date", category=DeprecationWarning)
        env = gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def agent_position(env: gym.Env) -> np.ndarray:
    """Where the agent is, in world coordinates, through any wrappers.

    Navigation tasks: (x, y) of the point, the Reacher fingertip or the Ant torso (the positions
    their rewards use). Humanoid: (x, y) of the root (torso), qpos[0:2]. HalfCheetah, Hopper and
    Walker2d are planar, so only (x,): the root slide joint qpos[0], gymnasium's info x_position.
    """
    base = env.unwrapped
    if hasattr(base, "agent_position"):
        return base.agent_position()
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
    from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
    from gymnasium.envs.mujoco.humanoid_v5 import HumanoidEnv
    from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

    if isinstance(base, (HalfCheetahEnv, HopperEnv, Walker2dEnv)):
        return base.data.qpos[:1].copy()
    if isinstance(base, HumanoidEnv):
        return base.data.qpos[:2].copy()
    raise ValueError(f"no agent position is defined for {type(base).__name__}; supported: {list(ENV_IDS)}")
