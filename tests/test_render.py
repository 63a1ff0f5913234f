"""Loading a trained agent from its run directory (rdr/setup/loading.py) and rendering it (rdr/commands/render.py)."""

import json
import re
import shutil

import numpy as np
import pytest
import torch
from helpers import TINY, compose_config
from omegaconf import OmegaConf
from PIL import Image

import rdr.loop.train as train
import rdr.run.lifecycle as lifecycle
from rdr.algos import agent_class
from rdr.commands import render
from rdr.config.identity import identity_of
from rdr.setup.build import env_spec, make_run_env, run_parts
from rdr.setup.loading import agent_file, load_agent, load_config
from rdr.storage.checkpoint import read_agent
from rdr.storage.digests import NotAsWritten
from rdr.storage.records import RunDirectory


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny completed DARC run on 2DNav-v1 that keeps its last checkpoint (step 200) beside agent.pt."""
    path = tmp_path_factory.mktemp("run") / "darc"
    lifecycle.run(compose_config(*TINY, "keep_checkpoint=true"), path)
    return path


def fake_run(path, env, algo="darc"):
    """A run directory with an untrained agent, as training would leave it: result.json and agent.pt."""
    cfg = lifecycle.to_config(compose_config(*TINY, f"env={env}", f"algo={algo}", "beta=0"))
    env_ = make_run_env(cfg, 0)
    agent = agent_class(algo)(env_spec(env_), cfg.algo, cfg.algo.default_actors, 0.0, torch.device("cpu"), 0)
    path.mkdir(parents=True)
    (path / "result.json").write_text(json.dumps({"config": OmegaConf.to_container(OmegaConf.structured(cfg))}))
    torch.save(agent.state_dict(), path / "agent.pt")
    return path


def gif_frames(path):
    with Image.open(path) as gif:
        frames = []
        for i in range(gif.n_frames):
            gif.seek(i)
            frames.append(np.asarray(gif.convert("RGB")))
        return frames


# ----- rdr/setup/loading.py ---------------------------------------------------------------------------------------
def test_load_config_rebuilds_the_typed_config(run_dir):
    cfg = load_config(run_dir)
    expected = lifecycle.to_config(compose_config(*TINY, "keep_checkpoint=true"))
    assert cfg == expected and type(cfg.algo).__name__ == "DARCConfig"


def test_load_agent_takes_a_completed_runs_agent_pt_and_an_unfinished_runs_checkpoint(run_dir, tmp_path):
    cfg, agent = load_agent(run_dir)
    assert agent_file(run_dir).name == "agent.pt" and agent.n_actors == 2
    saved = torch.load(run_dir / "agent.pt", weights_only=True)
    assert all(torch.equal(v, saved["actors"][k]) for k, v in agent.actors.state_dict().items())

    copy = tmp_path / "unfinished"
    shutil.copytree(run_dir, copy)
    (copy / "agent.pt").unlink()
    with pytest.raises(NotAsWritten, match="agent.pt is missing"):  # completed: never an older checkpoint instead
        load_agent(copy)
    record = json.loads((copy / "result.json").read_text())
    (copy / "result.json").write_text(json.dumps({**record, "status": "running", "final_return": None}))
    _, resumed = load_agent(copy)
    checkpoint = read_agent(copy / "checkpoint.pt")
    assert resumed.updates == checkpoint["updates"] < agent.updates
    assert all(torch.equal(v, checkpoint["actors"][k]) for k, v in resumed.actors.state_dict().items())

    (copy / "checkpoint.pt").unlink()
    with pytest.raises(FileNotFoundError, match="neither agent.pt .* nor checkpoint.pt"):
        load_agent(copy)
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        load_config(tmp_path / "nowhere")


def test_make_run_env_gives_the_trainers_task(tmp_path):
    """per_seed tasks: the env rebuilt from the config has the task the run trained and was evaluated on."""
    cfg = lifecycle.to_config(compose_config(*TINY, "env.task_mode=per_seed", "seed=3"))
    trainer = train.Trainer(cfg, run_parts(cfg, 2, torch.device("cpu")), RunDirectory(tmp_path),
                            identity_of(cfg, 2, "cpu"))
    rebuilt = make_run_env(cfg, cfg.seed + 100)
    np.testing.assert_array_equal(rebuilt.unwrapped.goal, trainer.eval_env.unwrapped.goal)
    np.testing.assert_array_equal(rebuilt.unwrapped.goal, trainer.env.unwrapped.goal)


# ----- rdr/commands/render.py: 2D tasks, drawn with matplotlib -------------------------------------------------------
def test_2d_gif_of_the_trained_policy(run_dir, tmp_path, capsys):
    out = tmp_path / "nav.gif"
    assert render.main([str(run_dir), "--out", str(out), "--max-steps", "6", "--size", "160"]) == 0
    assert "wrote" in capsys.readouterr().out
    frames = gif_frames(out)
    assert len(frames) == 7 and frames[0].shape == (160, 160, 3)
    assert not np.array_equal(frames[0], frames[-1])  # the point moved


def test_2d_render_says_what_it_renders_shows_progress_and_stops_at_the_episodes_end(run_dir, tmp_path, capsys,
                                                                                     monkeypatch):
    monkeypatch.setattr(render, "PLANE_MAX_FRAMES", 11)  # the default stride keeps a video this many frames long
    out = tmp_path / "nav.gif"
    assert render.main([str(run_dir), "--out", str(out), "--size", "96"]) == 0
    err = capsys.readouterr().err
    # the tiny run's episodes last 50 steps (env.max_episode_steps) unless they reach the goal
    steps = int(re.search(r"from reset seed 100: (\d+) steps \(episode return -?[\d.]+\), 11 frames ->", err)[1])
    assert steps == 50 and "11/11" in err  # the progress bar's last state
    assert len(gif_frames(out)) == 11  # steps 0, 5, ..., 50: the episode's end, then nothing more


def test_2d_frames_label_their_axes(run_dir):
    geometry = render.task_geometry(make_run_env(load_config(run_dir), 100))
    _, ax = render.plane_axes(np.zeros((3, 2)), geometry, "t", 96)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x position", "y position")


def test_gif_frames_are_streamed_as_changed_rectangles_and_read_back_exactly(tmp_path):
    frames = []
    for t in range(12):  # a 3-colour scene: a square moving over a background, a fixed bar
        frame = np.full((40, 50, 3), 240, dtype=np.uint8)
        frame[30:35, :] = (10, 20, 200)
        frame[5 + t:10 + t, 5 + 2 * t:10 + 2 * t] = (200, 30, 30)
        frames.append(frame)
    frames.append(frames[-1].copy())  # an unchanged frame
    render.write_gif(iter(frames), tmp_path / "a.gif", duration_ms=40)
    read = gif_frames(tmp_path / "a.gif")
    assert len(read) == len(frames) and all(np.array_equal(a, b) for a, b in zip(read, frames))
    with Image.open(tmp_path / "a.gif") as gif:
        assert gif.info["loop"] == 0 and gif.info["duration"] == 40


@pytest.mark.parametrize(("steps", "stride", "frames"), [(6, 3, 3), (7, 3, 4), (6, 1, 7)])
def test_stride_keeps_every_kth_frame_and_the_last(run_dir, tmp_path, steps, stride, frames):
    out = tmp_path / "nav.gif"
    render.render_run(run_dir, out, max_steps=steps, stride=stride, size=96)
    assert len(gif_frames(out)) == frames


def test_bad_output_and_missing_ffmpeg_are_clear(run_dir, tmp_path, monkeypatch, capsys):
    assert render.main([str(run_dir), "--out", str(tmp_path / "nav.avi")]) == 1
    assert "give a .gif or .mp4" in capsys.readouterr().err
    monkeypatch.setattr(render, "has_ffmpeg", lambda: False)
    assert render.main([str(run_dir), "--out", str(tmp_path / "nav.mp4")]) == 1
    assert 'imageio-ffmpeg package: pip install -e ".[render]"' in capsys.readouterr().err


def test_2d_mp4_where_ffmpeg_is_installed(run_dir, tmp_path):
    if not render.has_ffmpeg():
        pytest.skip(render.FFMPEG_HELP)
    out = tmp_path / "nav.mp4"
    render.render_run(run_dir, out, max_steps=4, size=160)
    assert out.stat().st_size > 0


# ----- rdr/commands/render.py: MuJoCo tasks, offscreen --------------------------------------------------------------
@pytest.fixture
def gl(monkeypatch):
    """The headless OpenGL backend that works here; the test is skipped, with the fix, where none does."""
    try:
        backend = render.gl_backend()
    except render.RendererMissing as err:
        pytest.skip(str(err))
    monkeypatch.setenv("MUJOCO_GL", backend)  # render_run sets it too; this restores it afterwards
    return backend


@pytest.mark.parametrize("env", ["ant_nav", "halfcheetah"])
def test_mujoco_gif_offscreen(gl, env, tmp_path):
    run = fake_run(tmp_path / env, env)
    out, _ = render.render_run(run, tmp_path / f"{env}.gif", max_steps=3, stride=1, size=96)
    frames = gif_frames(out)
    assert len(frames) == 4 and frames[0].shape == (96, 96, 3)
    assert frames[-1].std() > 10  # a scene, not a blank frame


def test_missing_renderer_names_the_packages(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "_backend_works", lambda name: False)
    with pytest.raises(render.RendererMissing, match="libegl-mesa0.*\n.*libosmesa6"):
        render.gl_backend()
    run = fake_run(tmp_path / "ant", "ant_nav")
    assert render.main([str(run), "--out", str(tmp_path / "ant.gif")]) == 1
    assert "MUJOCO_GL" in capsys.readouterr().err
