"""ReacherNav, AntNav, the locomotion tasks, make_env and the conf/env files.

Rewards are recomputed from the simulator state read after the step (env.unwrapped.data).
"""

import pickle
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from omegaconf import OmegaConf

from rdr.envs import (
    ENV_IDS,
    LOCOMOTION_IDS,
    NAVIGATION_IDS,
    TASK_MODES,
    agent_position,
    make_env,
    validate_env,
)

REACHER, ANT = "RDR/ReacherNav-v0", "RDR/AntNav-v0"
CONF_DIR = Path(__file__).resolve().parents[1] / "conf" / "env"


@pytest.fixture(autouse=True)
def _in_tmp_dir(tmp_path, monkeypatch):
    # MuJoCo appends its warnings (Humanoid's deprecated settotalmass) to ./MUJOCO_LOG.TXT
    monkeypatch.chdir(tmp_path)


def body_xy(env, name):
    return env.unwrapped.data.body(name).xpos[:2].copy()


def arm_angles_for(x, y, l1=0.1, l2=0.11):
    """Inverse kinematics of the two-link arm (elbow-up solution)."""
    q2 = np.arccos((x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2))
    q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return q1, q2


def test_reacher_reset_state_and_observation_layout():
    env = make_env(REACHER, seed=0)
    obs, _ = env.reset()
    data = env.unwrapped.data
    np.testing.assert_array_equal(data.qpos, [0.0, 0.0, 0.1, 0.1])  # arm at 0, target (0.1, 0.1)
    np.testing.assert_array_equal(data.qvel, np.zeros(4))
    assert obs.dtype == np.float32 and obs.shape == (10,) == env.observation_space.shape
    # cos q, sin q, target x-y, qdot, fingertip - target (x-y)
    expected = [1, 1, 0, 0, 0.1, 0.1, 0, 0, 0.11, -0.1]
    np.testing.assert_allclose(obs, expected, atol=1e-7)
    np.testing.assert_allclose(agent_position(env), [0.21, 0.0], atol=1e-12)
    np.testing.assert_allclose(env.action_space.low, [-1, -1])
    np.testing.assert_allclose(env.action_space.high, [1, 1])


def test_reacher_step_reward_by_hand():
    env = make_env(REACHER, seed=0)
    env.reset()
    obs, reward, terminated, truncated, info = env.step(np.float32([2.0, -0.5]))
    tip, target = body_xy(env, "fingertip"), body_xy(env, "target")
    distance = np.linalg.norm(tip - target)
    assert reward == pytest.approx(-distance - 1e-4 * (1.0 + 0.25), abs=1e-9)  # action clipped to 1
    assert info["distance"] == pytest.approx(distance)
    np.testing.assert_allclose(obs[8:], tip - target, atol=1e-6)
    np.testing.assert_allclose(agent_position(env), tip)
    assert not terminated and not truncated
    assert env.unwrapped.data.qpos[0] > 0  # the first joint turned the way of the torque


def test_reacher_fingertip_on_target_terminates():
    env = make_env(REACHER, seed=0)
    env.reset()
    base = env.unwrapped
    q1, q2 = arm_angles_for(0.1, 0.1)
    base.set_state(np.array([q1, q2, 0.1, 0.1]), np.zeros(4))
    _, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["distance"] < 1e-3 and reward == pytest.approx(-info["distance"])
    assert terminated and not truncated


def test_reacher_per_episode_targets_are_observed_and_reachable():
    env = make_env(REACHER, seed=4, task_mode="per_episode")
    goals = set()
    for _ in range(20):
        obs, _ = env.reset()
        goal = np.array(env.unwrapped.task_geometry()["goal"])
        assert obs.shape == (10,)
        np.testing.assert_allclose(obs[4:6], goal, atol=1e-7)
        np.testing.assert_allclose(body_xy(env, "target"), goal)
        assert np.linalg.norm(goal) < 0.2 and np.linalg.norm(goal - [0.21, 0.0]) >= 0.02
        goals.add(tuple(goal))
    assert len(goals) == 20
    per_seed = [make_env(REACHER, seed=s, task_mode="per_seed").unwrapped.goal for s in (9, 9, 10)]
    np.testing.assert_array_equal(per_seed[0], per_seed[1])
    assert not np.array_equal(per_seed[0], per_seed[2])


def test_ant_reset_state_and_observation_layout():
    env = make_env(ANT, seed=0)
    obs, _ = env.reset()
    base = env.unwrapped
    np.testing.assert_array_equal(base.data.qpos, base.init_qpos)  # no reset noise
    np.testing.assert_array_equal(base.data.qvel, np.zeros(14))
    assert obs.dtype == np.float32 and obs.shape == (27,) == env.observation_space.shape
    expected = np.concatenate([base.data.qpos[2:], base.data.qvel]).astype(np.float32)
    np.testing.assert_array_equal(obs, expected)
    np.testing.assert_array_equal(agent_position(env), [0.0, 0.0])
    assert env.action_space.shape == (8,)
    assert env.unwrapped.task_geometry()["goal"] == (1.0, 1.0)


def test_ant_step_reward_by_hand():
    env = make_env(ANT, seed=0)
    env.reset()
    action = np.linspace(-2.0, 2.0, 8, dtype=np.float32)
    obs, reward, terminated, truncated, _ = env.step(action)
    data = env.unwrapped.data
    torso = body_xy(env, "torso")
    clipped = np.clip(action, -1.0, 1.0)
    contact = np.sum(np.clip(data.cfrc_ext, -1.0, 1.0) ** 2)
    expected = -np.linalg.norm(torso - [1.0, 1.0]) + 0.2 - 0.01 * np.sum(clipped**2) - 1e-4 * contact
    assert reward == pytest.approx(expected, abs=1e-9)
    np.testing.assert_allclose(obs, np.concatenate([data.qpos[2:], data.qvel]).astype(np.float32))
    assert not terminated and not truncated


def test_ant_goal_box_terminates():
    env = make_env(ANT, seed=0)
    env.reset()
    base = env.unwrapped
    qpos = base.init_qpos.copy()
    qpos[:2] = [1.0, 1.0]  # torso placed on the goal, upright
    base.set_state(qpos, np.zeros(14))
    _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert np.all(np.abs(body_xy(env, "torso") - 1.0) < 0.01) and base.is_healthy
    assert terminated and not truncated and info["distance"] < 0.01


def test_ant_unhealthy_terminates():
    env = make_env(ANT, seed=0)
    env.reset()
    base = env.unwrapped
    qpos = base.init_qpos.copy()
    qpos[2] = 1.5  # torso above the healthy range [0.2, 1.0]
    base.set_state(qpos, np.zeros(14))
    _, _, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert terminated and not truncated and not base.is_healthy
    assert info["reward_survive"] == 0.2  # paid every step, as in the source


@pytest.mark.parametrize("env_id", [REACHER, ANT])
def test_time_limit_truncates_without_terminating(env_id):
    env = make_env(env_id, seed=0, max_episode_steps=3)
    env.reset()
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    flags = [env.step(zero)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    assert make_env(env_id, seed=0).spec.max_episode_steps == 1000


def test_ant_goal_and_relative_goal_options_extend_the_observation():
    env = make_env(ANT, seed=3, task_mode="per_episode", obs_include_rel_goal=True)
    assert env.observation_space.shape == (31,)
    goals = set()
    for _ in range(5):
        obs, _ = env.reset()
        goal = np.array(env.unwrapped.task_geometry()["goal"])
        assert obs.shape == (31,)
        np.testing.assert_allclose(obs[27:29], agent_position(env) - goal, atol=1e-6)
        np.testing.assert_allclose(obs[29:], goal, atol=1e-6)
        assert np.linalg.norm(goal) == pytest.approx(np.sqrt(2))
        goals.add(tuple(goal))
    assert len(goals) == 5
    assert make_env(ANT, seed=3, obs_include_rel_goal=True).observation_space.shape == (29,)
    assert make_env(ANT, seed=3, task_mode="per_episode").observation_space.shape == (29,)
    per_seed = [make_env(ANT, seed=s, task_mode="per_seed") for s in (3, 3, 4)]
    assert per_seed[0].observation_space.shape == (27,)
    np.testing.assert_array_equal(per_seed[0].unwrapped.goal, per_seed[1].unwrapped.goal)
    assert not np.array_equal(per_seed[0].unwrapped.goal, per_seed[2].unwrapped.goal)


@pytest.mark.filterwarnings("ignore:.*Box observation space m")  # unbounded, like every MuJoCo task
@pytest.mark.parametrize("task_mode", TASK_MODES)
@pytest.mark.parametrize("env_id", NAVIGATION_IDS)
def test_navigation_tasks_pass_the_gymnasium_env_checker(env_id, task_mode):
    check_env(make_env(env_id, 0, task_mode=task_mode).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_agent_position_on_every_task(env_id):
    env = make_env(env_id, seed=0)
    env.reset()
    env.step(env.action_space.sample())
    position = agent_position(env)
    data = getattr(env.unwrapped, "data", None)
    expected = {
        "HalfCheetah-v5": lambda: data.qpos[:1],
        "Hopper-v5": lambda: data.qpos[:1],
        "Walker2d-v5": lambda: data.qpos[:1],
        "Humanoid-v5": lambda: data.qpos[:2],
        "RDR/Nav2D-v1": lambda: env.unwrapped.agent_position(),
        "RDR/Nav2D-v2": lambda: env.unwrapped.agent_position(),
        "RDR/ReacherNav-v0": lambda: data.body("fingertip").xpos[:2],
        "RDR/AntNav-v0": lambda: data.body("torso").xpos[:2],
    }[env_id]()
    np.testing.assert_array_equal(position, expected)
    assert position.shape == ((1,) if env_id in LOCOMOTION_IDS[:3] else (2,))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_env_seeding_is_deterministic(env_id):
    envs = [make_env(env_id, seed=7) for _ in range(2)]
    np.testing.assert_array_equal(envs[0].reset()[0], envs[1].reset()[0])
    actions = [env.action_space.sample() for env in envs]
    np.testing.assert_array_equal(*actions)
    np.testing.assert_array_equal(envs[0].step(actions[0])[0], envs[1].step(actions[1])[0])
    assert not np.array_equal(make_env(env_id, seed=8).action_space.sample(), actions[0])


def test_locomotion_tasks_take_no_task_mode_but_their_own_options():
    with pytest.raises(ValueError, match=r"task_mode='fixed' is not allowed for Hopper-v5, which has one"):
        make_env("Hopper-v5", 0, task_mode="fixed")
    with pytest.raises(ValueError, match=r"goal=\(1, 1\) is not an option of Hopper-v5 \(its options: .*xml_file"):
        validate_env("Hopper-v5", None, {"goal": (1, 1)})
    validate_env("Hopper-v5", None, {"ctrl_cost_weight": 0.0})  # a Hopper-v5 option passes
    with pytest.raises(ValueError, match=r"obs_include_rel_goal='yes' is not allowed; choose one of \[False"):
        make_env(ANT, 0, obs_include_rel_goal="yes")
    with pytest.raises(ValueError, match=r"goal=\(0.3, 0.0\) is not allowed; the arm reaches only"):
        make_env(REACHER, 0, goal=(0.3, 0.0))


@pytest.mark.parametrize("path", sorted(CONF_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_env_config_builds_its_task(path):
    cfg = OmegaConf.load(path)
    assert list(cfg) == ["name", "id", "max_episode_steps", "task_mode", "kwargs"]
    assert cfg.name == path.stem and cfg.id in ENV_IDS
    assert (cfg.task_mode is None) == (cfg.id in LOCOMOTION_IDS)
    validate_env(cfg.id, cfg.task_mode, cfg.kwargs)
    env = make_env(cfg.id, 0, cfg.max_episode_steps, cfg.task_mode, **cfg.kwargs)
    assert env.spec.max_episode_steps == 1000


def test_there_is_one_config_per_task_besides_the_labelled_variants():
    ids = {p.stem: OmegaConf.load(p).id for p in CONF_DIR.glob("*.yaml")}
    variants = {"nav2d_v1_far": "RDR/Nav2D-v1"}  # a reconstruction with its own start (docs/tasks.md)
    assert {name: ids.pop(name) for name in variants} == variants
    assert sorted(ids.values()) == sorted(ENV_IDS)


@pytest.mark.parametrize(
    ("env_id", "kwargs"), [(REACHER, {"goal": (0.0, 0.14)}), (ANT, {"obs_include_rel_goal": True})]
)
def test_copies_keep_the_task_options(env_id, kwargs):
    # gymnasium's MuJoCo envs pickle by re-running the constructor with the recorded arguments
    copy = pickle.loads(pickle.dumps(make_env(env_id, 0, **kwargs).unwrapped))
    copy.reset(seed=0)
    original = make_env(env_id, 0, **kwargs).unwrapped
    assert copy.observation_space == original.observation_space
    assert copy.task_geometry() == original.task_geometry()
