"""2DNav-v1 and 2DNav-v2: dynamics, reward, termination and task modes, checked by hand."""

import gymnasium as gym
import numpy as np
import pytest
from omegaconf import OmegaConf

from rdr.envs import agent_position, make_env, validate_env
from rdr.envs.references import REFERENCE_RETURNS

V1, V2 = "RDR/Nav2D-v1", "RDR/Nav2D-v2"


def step(env, action):
    return env.step(np.asarray(action, dtype=np.float32))


def test_v1_reset_state_and_spaces():
    env = make_env(V1, seed=0)
    obs, info = env.reset()
    assert obs.dtype == np.float32 and obs.shape == (2,)
    np.testing.assert_array_equal(obs, [0.0, 0.0])
    np.testing.assert_array_equal(agent_position(env), [0.0, 0.0])
    assert env.observation_space.shape == (2,) and env.observation_space.dtype == np.float32
    np.testing.assert_allclose(env.action_space.low, [-0.1, -0.1])
    np.testing.assert_allclose(env.action_space.high, [0.1, 0.1])
    geometry = env.unwrapped.task_geometry()
    assert geometry["start"] == (0.0, 0.0) and geometry["goal"] == (0.25, 0.25)
    assert geometry["goal_shape"] == "box" and geometry["goal_size"] == 0.01
    assert geometry["obstacles"] == [] and geometry["bounds"] == ((-2.0, 2.0), (-2.0, 2.0))


def test_v1_step_reward_by_hand_with_clipped_action():
    env = make_env(V1, seed=0)
    env.reset()
    obs, reward, terminated, truncated, _ = step(env, [0.05, -0.3])
    a = np.array([np.float32(0.05), -0.1])  # float32 as sent; y clipped to the bound
    p = a  # from the origin
    expected = -np.hypot(p[0] - 0.25, p[1] - 0.25) - 0.01 * np.sum(a**2)
    np.testing.assert_allclose(agent_position(env), p)
    np.testing.assert_allclose(obs, p.astype(np.float32))
    assert reward == pytest.approx(expected, abs=1e-12)
    assert not terminated and not truncated


def test_v1_position_is_clipped_to_the_box():
    env = make_env(V1, seed=0)
    env.reset()
    for _ in range(25):
        step(env, [0.1, -0.1])
    np.testing.assert_allclose(agent_position(env), [2.0, -2.0])


def test_v1_reaching_the_goal_box_terminates():
    env = make_env(V1, seed=0)
    env.reset()
    flags = [step(env, [0.1, 0.1])[2:4] for _ in range(2)]
    assert flags == [(False, False), (False, False)]  # at (0.2, 0.2): outside the 0.01 box
    _, reward, terminated, truncated, _ = step(env, [0.05, 0.05])  # ends at the goal (0.25, 0.25)
    np.testing.assert_allclose(agent_position(env), [0.25, 0.25], atol=1e-7)
    assert terminated and not truncated
    assert reward == pytest.approx(-0.01 * 0.005, abs=1e-7)  # (almost) no distance left


def test_goal_box_needs_both_coordinates_within_001():
    env = make_env(V1, seed=0, goal=(0.1, 0.1))
    env.reset()
    assert not step(env, [0.1, 0.05])[2]  # dx = 0 but dy = 0.05
    assert not step(env, [0.0, 0.035])[2]  # dy = 0.015
    assert step(env, [0.0, 0.01])[2]  # dy = 0.005


@pytest.mark.parametrize("env_id", [V1, V2])
def test_time_limit_truncates_without_terminating(env_id):
    env = make_env(env_id, seed=0, max_episode_steps=5)
    env.reset()
    flags = [step(env, [0.0, 0.0])[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    assert make_env(env_id, seed=0).spec.max_episode_steps == 1000


def test_v2_reset_state_and_irl_cs_layout():
    env = make_env(V2, seed=0)
    obs, _ = env.reset()
    assert obs.dtype == np.float32 and obs.shape == (2,)
    np.testing.assert_array_equal(obs, [-0.5, -0.5])
    geometry = env.unwrapped.task_geometry()
    assert geometry["goal"] == (0.5, 0.5) and geometry["bounds"] is None
    expected = [(-0.3, 0.2, 0.1), (0.25, 0.25, 0.15), (0.1, -0.1, 0.2)]
    np.testing.assert_allclose(geometry["obstacles"], expected)
    default = make_env(V2, seed=0, layout="default").unwrapped.task_geometry()
    np.testing.assert_allclose(default["obstacles"], [(0, 0, 0.1), (0, 0, 0.15), (0, 0, 0.2)])


def test_v2_move_into_a_disc_is_rejected():
    # layout "default": all discs at the origin, the largest has radius 0.2
    env = make_env(V2, seed=0, layout="default", obstacle_penalty=0.1)
    env.reset()
    for _ in range(3):
        _, _, _, _, info = step(env, [0.1, 0.1])
        assert not info["rejected"]
    p = np.array([-0.2, -0.2])  # 0.28 from the origin
    np.testing.assert_allclose(agent_position(env), p)
    _, reward, terminated, _, info = step(env, [0.1, 0.1])  # would end at (-0.1, -0.1), inside
    assert info["rejected"] and not terminated
    np.testing.assert_allclose(agent_position(env), p)
    expected = -np.hypot(*(p - 0.5)) - 0.01 * 0.02 - 0.1
    assert reward == pytest.approx(expected, abs=1e-12)
    _, reward, _, _, info = step(env, [0.1, -0.1])  # to (-0.1, -0.3): outside, accepted
    assert not info["rejected"]
    np.testing.assert_allclose(agent_position(env), [-0.1, -0.3])
    assert reward == pytest.approx(-np.hypot(0.6, 0.8) - 0.01 * 0.02, abs=1e-12)


def test_v2_agent_never_enters_a_disc():
    env = make_env(V2, seed=1)
    env.reset()
    discs = np.array(env.unwrapped.task_geometry()["obstacles"])
    rejected = 0
    for _ in range(300):
        # a drift toward the goal pushes the point through the blocking discs
        _, _, terminated, truncated, info = step(env, env.action_space.sample() + 0.05)
        rejected += info["rejected"]
        gaps = np.linalg.norm(agent_position(env) - discs[:, :2], axis=1) - discs[:, 2]
        assert (gaps > 0).all()
        if terminated or truncated:
            env.reset()
    assert rejected > 0


def test_v2_straight_diagonal_is_blocked():
    env = make_env(V2, seed=0)
    env.reset()
    infos = [step(env, [0.1, 0.1])[4] for _ in range(10)]
    assert any(info["rejected"] for info in infos)
    assert agent_position(env)[0] < 0.5


def test_per_seed_task_is_deterministic_in_the_seed_and_fixed_across_resets():
    goals = {}
    for seed in (3, 3, 4):
        env = make_env(V1, seed=seed, task_mode="per_seed")
        first = env.unwrapped.task_geometry()["goal"]
        for reset_seed in (None, 99):
            obs, _ = env.reset(seed=reset_seed)
            assert env.unwrapped.task_geometry()["goal"] == first
        assert obs.shape == (2,)
        goals.setdefault(seed, []).append(first)
    assert goals[3][0] == goals[3][1] and goals[3][0] != goals[4][0]
    assert all(abs(v) <= 0.5 for v in goals[4][0])
    # task_seed=s draws the same task as a first reset with seed s, whatever the reset seed
    env = make_env(V1, seed=123, task_mode="per_seed", task_seed=3)
    assert env.unwrapped.task_geometry()["goal"] == goals[3][0]


def test_per_episode_goal_changes_and_is_observed():
    env = make_env(V1, seed=5, task_mode="per_episode")
    assert env.observation_space.shape == (4,)
    goals = []
    for _ in range(3):
        obs, _ = env.reset()
        goal = env.unwrapped.task_geometry()["goal"]
        assert obs.shape == (4,) and obs.dtype == np.float32
        np.testing.assert_allclose(obs, np.float32([0.0, 0.0, *goal]))
        goals.append(goal)
    assert len(set(goals)) == 3
    obs, reward, _, _, _ = step(env, [0.0, 0.0])
    assert reward == pytest.approx(-np.hypot(*goals[-1]), abs=1e-12)
    np.testing.assert_allclose(obs[2:], np.float32(goals[-1]))


def test_v2_random_layouts_keep_clear_of_start_and_goal():
    env = make_env(V2, seed=2, task_mode="per_episode")
    assert env.observation_space.shape == (8,)
    layouts = set()
    for _ in range(50):
        obs, _ = env.reset()
        discs = np.array(env.unwrapped.task_geometry()["obstacles"])
        np.testing.assert_allclose(obs[2:], discs[:, :2].ravel().astype(np.float32))
        np.testing.assert_allclose(discs[:, 2], [0.1, 0.15, 0.2])
        assert (np.abs(discs[:, :2]) <= 0.5).all()
        for point in ((-0.5, -0.5), (0.5, 0.5)):
            assert (np.linalg.norm(discs[:, :2] - point, axis=1) - discs[:, 2] >= 0.05).all()
        layouts.add(tuple(obs[2:]))
    assert len(layouts) == 50
    fixed_per_seed = [make_env(V2, seed=8, task_mode="per_seed").unwrapped.obstacles() for _ in range(2)]
    np.testing.assert_array_equal(*fixed_per_seed)
    assert make_env(V2, seed=8, task_mode="per_seed").observation_space.shape == (2,)


def test_make_env_seeding_is_deterministic():
    first = [make_env(V2, seed=11, task_mode="per_episode") for _ in range(2)]
    np.testing.assert_array_equal(first[0].reset()[0], first[1].reset()[0])
    np.testing.assert_array_equal(first[0].action_space.sample(), first[1].action_space.sample())
    other = make_env(V2, seed=12, task_mode="per_episode")
    assert not np.array_equal(other.reset()[0], first[0].reset()[0])


@pytest.mark.parametrize(
    ("env_id", "task_mode", "kwargs", "message"),
    [
        (V1, "sometimes", {}, r"task_mode='sometimes' is not allowed; choose one of \['fixed', 'per_seed'"),
        (V2, None, {"layout": "maze"}, r"layout='maze' is not allowed; choose one of \['irl_cs', 'default'"),
        (V1, None, {"speed": 2}, r"speed=2 is not an option of RDR/Nav2D-v1 \(its options: goal, start, task_seed"),
        ("RDR/Nav2D-v9", None, {}, r"unknown env id 'RDR/Nav2D-v9'; the paper's tasks are \[.*RDR/Nav2D-v1"),
    ],
)
def test_validate_env_rejects_bad_options(env_id, task_mode, kwargs, message):
    with pytest.raises(ValueError, match=message):
        validate_env(env_id, task_mode, kwargs)
    with pytest.raises(ValueError, match=message):
        make_env(env_id, 0, task_mode=task_mode, **kwargs)


def test_validate_env_wants_task_mode_outside_kwargs():
    with pytest.raises(ValueError, match=r"task_mode='fixed' goes in the task_mode argument, not in kwargs"):
        validate_env(V1, None, {"task_mode": "fixed"})


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"task_mode": "per_seed", "layout": "default"}, r"layout='default' is only allowed with task_mode"),
        ({"task_mode": "fixed", "task_seed": 3}, r"task_seed=3 is only allowed with task_mode='per_seed'"),
        ({"obstacle_penalty": -0.1}, r"obstacle_penalty=-0.1 is not allowed; give a number >= 0"),
        ({"task_mode": "each"}, r"task_mode='each' is not allowed"),
    ],
)
def test_v2_constructor_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(V2, **kwargs)


@pytest.mark.parametrize("goal", [(0.1, 0.2, 0.3), (np.nan, 0.0), "far"])
def test_v1_rejects_a_malformed_goal(goal):
    with pytest.raises(ValueError, match=r"goal=.* is not allowed; give two finite numbers"):
        make_env(V1, 0, goal=goal)


def test_goal_is_only_for_the_fixed_task():
    with pytest.raises(ValueError, match=r"goal=.* is only allowed with task_mode='fixed'"):
        make_env(V1, 0, task_mode="per_seed", goal=(0.1, 0.1))


def test_rejects_a_bad_horizon():
    with pytest.raises(ValueError, match=r"max_episode_steps=0 is not allowed; give an int >= 1 or None"):
        make_env(V1, 0, max_episode_steps=0)


def test_options_from_an_omegaconf_config():
    kwargs = OmegaConf.create({"goal": [0.1, -0.2]})
    assert make_env(V1, 0, **kwargs).unwrapped.task_geometry()["goal"] == (0.1, -0.2)


def test_v1_far_starts_at_its_start_and_keeps_v1s_dynamics():
    """env=nav2d_v1_far (a reconstruction): v1 from (-0.5, -0.5) to (0.5, 0.5); one step (0.1, 0.1) by hand."""
    from helpers import compose_config

    cfg = compose_config("env=nav2d_v1_far").env
    env = make_env(cfg.id, 0, cfg.max_episode_steps, cfg.task_mode, **cfg.kwargs)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, [-0.5, -0.5])
    geometry = env.unwrapped.task_geometry()
    assert geometry["start"] == (-0.5, -0.5) and geometry["goal"] == (0.5, 0.5) and geometry["obstacles"] == []
    _, reward, terminated, _, _ = step(env, [0.1, 0.1])
    assert reward == pytest.approx(-0.9 * np.sqrt(2) - 0.01 * 0.02, abs=1e-7) and not terminated


@pytest.mark.parametrize(("start", "message"), [((3.0, 0.0), r"start=\(3.0, 0.0\) is not allowed; it must lie in"),
                                                ((np.inf, 0.0), r"give two finite numbers")])
def test_v1_rejects_a_bad_start(start, message):
    with pytest.raises(ValueError, match=message):
        make_env(V1, 0, start=start)


def test_the_v1_optimum_is_three_diagonal_steps():
    """benchmarks/nav_optimum.py against the hand computation: (0.1, 0.1) twice, then (0.05, 0.05) onto the
    goal; distances 0.15 sqrt 2, 0.05 sqrt 2, 0 after the steps, control cost 0.01 (0.02 + 0.02 + 0.005)."""
    from benchmarks.nav_optimum import distance_bound, point_plan

    plan = point_plan("nav2d_v1")
    expected = -(0.15 * np.sqrt(2) + 0.05 * np.sqrt(2) + 0.01 * (0.02 + 0.02 + 0.005))
    np.testing.assert_allclose(plan.actions, [[0.1, 0.1], [0.1, 0.1], [0.05, 0.05]], atol=1e-12)
    assert plan.value == pytest.approx(expected, abs=1e-12) and plan.terminated
    assert plan.replayed == pytest.approx(expected, abs=1e-12)  # the real env gives the plan that return
    assert REFERENCE_RETURNS["nav2d_v1"].optimum.value == round(plan.replayed, 4)  # the tasks' table holds it
    assert distance_bound((0.0, 0.0), (0.25, 0.25)) == pytest.approx(-0.2 * np.sqrt(2), abs=1e-12)
