"""Recorded trajectories (rdr/recording/trajectory_log.py) and their pictures (analysis/trajectories.py)."""

import json
import random
import shutil

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import TINY, assert_states_equal, compose_config

import rdr.loop.train as train
import rdr.run.lifecycle as lifecycle
from analysis import trajectories as plots
from rdr.algos import agent_class
from rdr.envs import ENV_IDS, agent_position, make_env
from rdr.recording.trajectory_log import (
    PERTURBATIONS,
    load_trajectories,
    perturb,
    record_trajectories,
    save_trajectories,
    trajectory_file,
)
from rdr.setup.build import env_spec, make_run_env
from rdr.setup.loading import load_agent

TIMING = ["wall_time_s", "env_steps_per_s"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny completed DARC run on 2DNav-v1 (50-step episodes); its checkpoint is kept."""
    path = tmp_path_factory.mktemp("run") / "darc"
    lifecycle.run(compose_config(*TINY, "keep_checkpoint=true"), path)
    return path


@pytest.fixture(scope="module")
def loaded(run_dir):
    return load_agent(run_dir)


def record(loaded, **kwargs):
    cfg, agent = loaded
    kwargs = {"n_perturbed": 2, "seed": cfg.seed + 100, "step": 300, **kwargs}
    return record_trajectories(agent, lambda: make_run_env(cfg, cfg.seed + 100), **kwargs)


def rollout(env, act, seed):
    """A plain single-env episode: the reference the lockstep recorder must reproduce."""
    obs, _ = env.reset(seed=seed)
    path, done = [agent_position(env)], False
    while not done:
        obs, _, terminated, truncated, _ = env.step(act(obs))
        path.append(agent_position(env))
        done = terminated or truncated
    return np.array(path)


def test_shape_start_state_and_the_recorded_paths(loaded):
    cfg, agent = loaded
    data = record(loaded)
    n_starts, n_policies, horizon = 3, 3, cfg.env.max_episode_steps
    assert data["positions"].shape == (n_starts, n_policies, horizon + 1, 2)
    assert data["lengths"].shape == data["returns"].shape == (n_starts, n_policies)
    assert list(data["labels"]) == ["actor 1", "actor 2", "evaluation policy"]
    np.testing.assert_array_equal(data["positions"][0, :, 0], np.zeros((n_policies, 2)))  # 2DNav-v1 starts at 0
    for s in range(n_starts):
        for p in range(n_policies):
            n = data["lengths"][s, p]
            assert np.isfinite(data["positions"][s, p, : n + 1]).all()
            assert np.isnan(data["positions"][s, p, n + 1 :]).all()
    geometry = json.loads(str(data["geometry"]))
    assert geometry["goal"] == [0.25, 0.25] and str(data["env_id"]) == "RDR/Nav2D-v1" and int(data["step"]) == 300

    # the batched lockstep recording equals plain one-env episodes of each policy from the nominal start
    env = make_run_env(cfg, 0)

    def actor(i):
        def act(obs):
            with torch.no_grad():
                return agent.actor_outputs(torch.as_tensor(obs, dtype=torch.float32)[None])[0][i, 0].numpy()
        return act

    for p, act in enumerate([actor(0), actor(1), agent.eval_act]):
        expected = rollout(env, act, cfg.seed + 100)
        np.testing.assert_allclose(data["positions"][0, p, : len(expected)], expected, rtol=0, atol=1e-6)
        assert data["lengths"][0, p] == len(expected) - 1


def test_file_round_trip_without_pickles(loaded, tmp_path):
    data = record(loaded, max_steps=5)
    path = save_trajectories(trajectory_file(tmp_path, 300), data)
    assert path == tmp_path / "trajectories" / "step300.npz"
    back = load_trajectories(path)
    assert set(back) == set(data)
    for key in data:
        np.testing.assert_array_equal(back[key], data[key])
    assert back["positions"].shape[2] == 6  # max_steps caps the horizon


def test_perturbed_starts_differ_and_are_deterministic_in_the_seed(loaded):
    a, b = record(loaded, max_steps=3), record(loaded, max_steps=3)
    np.testing.assert_array_equal(a["positions"], b["positions"])
    starts = a["positions"][:, :, 0]
    assert (starts == starts[:, :1]).all()  # every policy of a start starts at the same state
    offsets = starts[1:, 0] - starts[0, 0]
    assert (np.abs(offsets) <= PERTURBATIONS["RDR/Nav2D-v1"].position).all() and (np.abs(offsets) > 0).all()
    assert not np.allclose(starts[1, 0], starts[2, 0])
    other = record(loaded, max_steps=3, seed=7)["positions"][1:, 0, 0]
    assert not np.allclose(other, starts[1:, 0])
    # start k does not depend on how many perturbed starts are asked for
    one = record(loaded, max_steps=3, n_perturbed=1)["positions"][:, 0, 0]
    np.testing.assert_array_equal(one, starts[:2, 0])


def test_recording_leaves_the_global_rngs_and_the_agent_unchanged(loaded):
    _, agent = loaded
    before = (random.getstate(), np.random.get_state(), torch.get_rng_state().clone())
    state = _copy(agent.state_dict())
    record(loaded, max_steps=10)
    after = (random.getstate(), np.random.get_state(), torch.get_rng_state())
    assert before[0] == after[0] and torch.equal(before[2], after[2])
    assert all(np.array_equal(x, y) for x, y in zip(before[1], after[1]))
    assert_states_equal(state, agent.state_dict())


def test_recording_at_every_evaluation_leaves_training_unchanged(run_dir, tmp_path, monkeypatch):
    """Trajectories recorded during training touch neither the training nor the evaluation streams."""
    original = train.Trainer.log_eval
    cfg_seed = compose_config(*TINY).seed

    def log_eval_and_record(self, *args):
        original(self, *args)
        step = self.progress.step
        data = record_trajectories(self.agent, lambda: make_run_env(self.cfg, cfg_seed + 100), 3, cfg_seed + 100,
                                   None, step)
        save_trajectories(trajectory_file(self.run_dir.path, step), data)

    monkeypatch.setattr(train.Trainer, "log_eval", log_eval_and_record)
    lifecycle.run(compose_config(*TINY), tmp_path)
    assert sorted(p.name for p in (tmp_path / "trajectories").iterdir()) == ["step100.npz", "step200.npz",
                                                                             "step300.npz"]
    for name in ("eval.csv", "train.csv"):
        a, b = pd.read_csv(run_dir / name), pd.read_csv(tmp_path / name)
        pd.testing.assert_frame_equal(a.drop(columns=TIMING, errors="ignore"), b.drop(columns=TIMING, errors="ignore"))


def test_every_task_has_a_documented_perturbation():
    assert set(PERTURBATIONS) == set(ENV_IDS)


def test_mujoco_perturbation_moves_the_arm_not_the_target():
    env = make_env("RDR/ReacherNav-v0", seed=0)
    base = env.unwrapped
    env.reset(seed=0)
    qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
    obs = perturb(env, np.random.default_rng(1))
    p = PERTURBATIONS["RDR/ReacherNav-v0"]
    moved = np.abs(base.data.qpos[:2] - qpos[:2])
    assert (moved > 0).all() and (moved <= p.position).all()
    assert (np.abs(base.data.qvel[:2] - qvel[:2]) <= p.velocity).all()
    np.testing.assert_array_equal(base.data.qpos[2:], qpos[2:])  # the target's slide joints
    np.testing.assert_allclose(obs, base._get_obs())
    env.reset(seed=0)
    np.testing.assert_array_equal(perturb(env, np.random.default_rng(1)), obs)


def untrained(env):
    """An untrained agent for the task config `env`: pictures and shapes need no learning."""
    cfg = lifecycle.to_config(compose_config(*TINY, f"env={env}"))
    env = make_run_env(cfg, 0)
    agent = agent_class(cfg.algo.name)(env_spec(env), cfg.algo, 2, 0.0, torch.device("cpu"), 0)
    return cfg, agent


def test_locomotion_records_x_from_the_reset_state():
    cfg, agent = untrained("halfcheetah")
    data = record_trajectories(agent, lambda: make_run_env(cfg, 5), n_perturbed=1, seed=5, max_steps=4, step=0)
    assert data["positions"].shape == (2, 3, 5, 1) and json.loads(str(data["geometry"])) is None
    env = make_run_env(cfg, 0)
    env.reset(seed=5)
    np.testing.assert_array_equal(data["positions"][0, :, 0, 0], env.unwrapped.data.qpos[0])
    assert (data["lengths"] == 4).all()


# ----- pictures --------------------------------------------------------------------------------------------
def fake_run(path, data, beta, env="nav2d_v1", algo="darc", seed=0):
    """A run directory as analysis sees it: result.json's labels and one trajectory file."""
    path.mkdir(parents=True)
    n_actors = len(data["labels"]) - 1
    (path / "result.json").write_text(json.dumps({"algo": algo, "env": env, "beta": beta, "n_actors": n_actors,
                                                  "seed": seed, "status": "completed", "final_return": None,
                                                  "steps": 0, "total_steps": 0, "identity": {}}))
    save_trajectories(trajectory_file(path, int(data["step"])), data)
    return path


def test_figure_pairs_baseline_and_rdr_with_one_line_per_actor(loaded, tmp_path):
    data = record(loaded)
    rdr = fake_run(tmp_path / "rdr", data, beta=0.001)
    base = fake_run(tmp_path / "base", data, beta=0.0)
    runs = [plots.load_run(rdr), plots.load_run(base)]
    fig = plots.trajectory_figure(runs)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 2
    assert "(β=0)" in axes[0].get_title() and "Ours+DARC" in axes[1].get_title()  # baseline left, RDR right
    assert axes[0].get_xlim() == axes[1].get_xlim() and axes[0].get_ylim() == axes[1].get_ylim()
    for ax in axes:
        labelled = [line for line in ax.get_lines() if not line.get_label().startswith("_")]
        assert [line.get_label().split(" (")[0] for line in labelled] == ["actor 1", "actor 2", "evaluation policy"]
        assert len(ax.get_lines()) == 3 * 3  # starts x policies
        assert labelled[-1].get_linestyle() == "--" and labelled[-1].get_color() == "black"
        assert labelled[0].get_color() != labelled[1].get_color()
        assert len(ax.patches) >= 2  # the goal box and the bounds
    # the goal lies inside the shared view
    (x0, x1), (y0, y1) = axes[0].get_xlim(), axes[0].get_ylim()
    assert x0 < 0.25 < x1 and y0 < 0.25 < y1


def test_unpaired_runs_get_rows_and_obstacles_are_drawn(tmp_path):
    cfg, agent = untrained("nav2d_v2")
    data = record_trajectories(agent, lambda: make_run_env(cfg, 0), 1, 0, 5, 10)
    runs = [plots.load_run(fake_run(tmp_path / f"s{s}", data, 0.0, env="nav2d_v2", seed=s)) for s in (0, 1)]
    fig = plots.trajectory_figure(runs)
    assert len([ax for ax in fig.axes if ax.get_visible()]) == 2
    ax = fig.axes[0]
    circles = [p for p in ax.patches if type(p).__name__ == "Circle"]
    assert sorted(round(c.radius, 3) for c in circles) == [0.1, 0.15, 0.2]


def test_locomotion_figure_plots_x_over_time(tmp_path):
    cfg, agent = untrained("halfcheetah")
    data = record_trajectories(agent, lambda: make_run_env(cfg, 0), 1, 0, 6, 10)
    fig = plots.trajectory_figure([plots.load_run(fake_run(tmp_path / "hc", data, 0.0, env="halfcheetah"))])
    ax = fig.axes[0]
    assert ax.get_xlabel().startswith("environment step") and ax.get_ylabel() == "x position"
    np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), np.arange(7))


def test_cli_writes_png_and_pdf_and_picks_the_latest_step(loaded, run_dir, tmp_path, capsys):
    first = record(loaded, max_steps=5)
    run = fake_run(tmp_path / "runs" / "a", first, beta=0.001)
    later = dict(first, step=np.array(900))
    save_trajectories(trajectory_file(run, 900), later)
    assert plots.load_run(run).step == 900 and plots.load_run(run, step=300).step == 300
    assert plots.main([str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "trajectories.png").stat().st_size > 0
    assert (tmp_path / "out" / "trajectories.pdf").stat().st_size > 0
    assert plots.main([str(run), "--out", str(tmp_path / "out"), "--step", "5"]) == 1
    assert "no trajectories at step 5" in capsys.readouterr().err
    empty = tmp_path / "empty"
    shutil.copytree(run_dir, empty, ignore=shutil.ignore_patterns("trajectories"))
    assert plots.main([str(empty), "--out", str(tmp_path / "out")]) == 1
    assert "holds trajectories/step*.npz" in capsys.readouterr().err


def _copy(state):
    if isinstance(state, dict):
        return {k: _copy(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(_copy(v) for v in state)
    return state.clone() if torch.is_tensor(state) else state
