"""``python -m rdr.commands.render RUN_DIR --out FILE.gif|FILE.mp4``: a video of a run's trained evaluation policy.

MuJoCo tasks are rendered offscreen by MuJoCo itself, which needs an OpenGL that works without a display
or GPU: Mesa's software EGL (MUJOCO_GL=egl) or OSMesa (MUJOCO_GL=osmesa); see docs/behaviour.md. The
2D navigation tasks have no renderer of their own and are drawn with matplotlib. GIFs are written with
Pillow, one frame at a time; MP4s need ffmpeg through the imageio-ffmpeg package (the render extra).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import GifImagePlugin, Image
from tqdm import tqdm

from rdr.algos import Agent
from rdr.envs import agent_position
from rdr.messages import extras
from rdr.messages.wording import command_name
from rdr.recording.trajectory_log import task_geometry
from rdr.setup.build import make_run_env
from rdr.setup.loading import load_agent
from rdr.storage.checkpoint import CheckpointRejected

HEADLESS_BACKENDS = ("egl", "osmesa")
RENDERER_HELP = ("MuJoCo renders offscreen through Mesa's software OpenGL. Install one of\n"
                 "  EGL:    apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0   (MUJOCO_GL=egl)\n"
                 "  OSMesa: apt-get install libosmesa6                                       (MUJOCO_GL=osmesa)\n"
                 "MUJOCO_GL, if set, picks the backend; unset, the first of egl, osmesa that works is used.")
FFMPEG_HELP = extras.hint("writing .mp4", "imageio_ffmpeg") + " (it ships an ffmpeg binary), or write a .gif"
GIF_MAX_FPS = 50  # browsers play GIF frame delays under 20 ms at 100 ms
PLANE_TASKS = ("RDR/Nav2D-v1", "RDR/Nav2D-v2")  # no MuJoCo model: drawn with matplotlib
PLANE_FPS = 30  # 2D tasks have no physical time step ...
PLANE_MIN_SECONDS = 2.0  # ... and a trained policy may need only 3 of them: slow short episodes down
PLANE_MAX_FRAMES = 300  # 10 s at 30 frames/s: a 1000-step episode keeps every 4th step (the trail shows them all)


class RendererMissing(RuntimeError):
    """No offscreen OpenGL for MuJoCo, or no ffmpeg for an mp4."""


def _backend_works(name: str) -> bool:
    """Whether MuJoCo can open an offscreen context with `name`. Tried in a child process: PyOpenGL binds
    its platform once per process, so a failed attempt here would spoil the next one."""
    code = f"from mujoco.{name} import GLContext\nc = GLContext(8, 8)\nc.make_current()\nc.free()"
    env = {**os.environ, "MUJOCO_GL": name, "PYOPENGL_PLATFORM": name}
    try:
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=60).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def gl_backend() -> str:
    """The MUJOCO_GL to render with: the environment's if set, else the first headless backend that works."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        if not _backend_works(chosen):
            raise RendererMissing(f"MUJOCO_GL={chosen} is set, but MuJoCo cannot open an offscreen context "
                                  f"with it.\n{RENDERER_HELP}")
        return chosen
    for name in HEADLESS_BACKENDS:
        if _backend_works(name):
            return name
    raise RendererMissing(f"no offscreen OpenGL works here (tried MUJOCO_GL={', '.join(HEADLESS_BACKENDS)}).\n"
                          + RENDERER_HELP)


def has_ffmpeg() -> bool:
    return extras.installed("imageio_ffmpeg")


class Episode:
    """The evaluation policy's episode from reset(seed), stepped by iterating over it: yields (t, last)
    after the reset (t = 0) and after every step; `total` is the return so far."""

    def __init__(self, agent: Agent, env: gym.Env, seed: int, max_steps: int | None) -> None:
        self.agent, self.env, self.seed, self.max_steps = agent, env, seed, max_steps
        self.total = 0.0

    def __iter__(self) -> Iterator[tuple[int, bool]]:
        obs, _ = self.env.reset(seed=self.seed)
        t, last = 0, self.max_steps == 0
        yield t, last
        while not last:
            obs, reward, terminated, truncated, _ = self.env.step(self.agent.eval_act(obs))
            t, self.total = t + 1, self.total + float(reward)
            last = terminated or truncated or t == self.max_steps
            yield t, last


class MujocoCamera:
    """Frames of `size` pixels from MuJoCo's offscreen renderer. Locomotion: the camera follows the agent,
    which would otherwise run out of view; a navigation goal the model does not draw (AntNav's) gets a
    green disc. Shadows and reflections are off: they take most of software OpenGL's time (docs/behaviour.md)."""

    def __init__(self, env: gym.Env, size: int) -> None:
        self.env, self.base = env, env.unwrapped
        geometry = task_geometry(env)
        self.follow = geometry is None
        model = self.base.model
        bodies = {model.body(i).name for i in range(model.nbody)}
        self.goal = None if geometry is None or "target" in bodies else geometry["goal"]
        # the frame size, before the first render creates the context (the navigation envs take no width)
        renderer, buffer = self.base.mujoco_renderer, model.vis.global_
        renderer.width = renderer.height = size
        buffer.offwidth, buffer.offheight = max(buffer.offwidth, size), max(buffer.offheight, size)
        try:
            env.render()  # opens the GL context: fail here, with the fix, rather than deep inside MuJoCo
        except Exception as err:
            raise RendererMissing(f"MuJoCo could not render with MUJOCO_GL={os.environ.get('MUJOCO_GL')}: "
                                  f"{type(err).__name__}: {err}\n{RENDERER_HELP}") from err
        self.viewer = renderer.viewer
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            self.viewer.scn.flags[flag] = 0

    def __call__(self) -> np.ndarray:
        if self.follow:
            position = agent_position(self.env)
            self.viewer.cam.lookat[: len(position)] = position
        if self.goal is not None:  # markers last one frame
            self.viewer.add_marker(type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=np.array([*self.goal, 0.0]),
                                   size=np.array([0.1, 0.1, 0.005]), rgba=np.array([0.1, 0.8, 0.2, 0.8]))
        return self.env.render()


def frame_steps(last: int, stride: int) -> list[int]:
    """Every stride-th step of 0..last, and the last one."""
    return [*range(0, last, stride), last]


def plane_axes(positions: np.ndarray, geometry: dict, title: str, size: int) -> tuple[Figure, Axes]:
    """The 2D task drawn with matplotlib, framed to hold the episode's positions [T + 1, 2] and the task."""
    from analysis.trajectories import draw_task, padded_limits, task_points

    fig = Figure(figsize=(size / 100, size / 100), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    draw_task(ax, geometry)
    (x0, y0), (x1, y1) = padded_limits(np.concatenate([positions, task_points(geometry)]))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set(xlabel="x position", ylabel="y position")
    ax.scatter(*positions[0], s=40, facecolor="none", edgecolor="black", marker="s", zorder=4)
    ax.set_title(title, fontsize=8)
    return fig, ax


def plane_frames(positions: np.ndarray, geometry: dict, title: str, size: int, steps: Sequence[int]
                 ) -> Iterator[np.ndarray]:
    """The 2D episode of positions [T + 1, 2]: an RGB frame at each of `steps`."""
    fig, ax = plane_axes(positions, geometry, title, size)
    canvas = fig.canvas
    # blitting: the task is drawn once, each frame redraws only the moving artists
    (trail,) = ax.plot([], [], "--", color="black", linewidth=1.5, animated=True)
    (point,) = ax.plot([], [], "o", color="black", markersize=6, animated=True)
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8, animated=True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    for t in steps:
        canvas.restore_region(background)
        trail.set_data(positions[: t + 1, 0], positions[: t + 1, 1])
        point.set_data(positions[t : t + 1, 0], positions[t : t + 1, 1])
        clock.set_text(f"step {t}")
        for artist in (trail, point, clock):
            ax.draw_artist(artist)
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()


def write_video(frames: Iterable[np.ndarray], path: Path, fps: float) -> None:
    """GIF via Pillow, MP4 via imageio-ffmpeg; frames are streamed, never all held in memory."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        write_gif(frames, path, round(1000 / min(fps, GIF_MAX_FPS)))
        return
    import imageio.v2 as imageio

    with imageio.get_writer(path, fps=fps, codec="libx264") as writer:
        for frame in frames:
            writer.append_data(frame)


def write_gif(frames: Iterable[np.ndarray], path: Path, duration_ms: int) -> None:
    """An animated GIF written frame by frame (Pillow's save_all holds every frame until the end). Each frame
    after the first is the rectangle that changed, with its own palette, drawn over the previous one."""
    previous = None
    with open(path, "wb") as fp:
        for frame in frames:
            left, top, right, bottom = (0, 0, frame.shape[1], frame.shape[0]) if previous is None \
                else _changed_box(previous, frame)
            image = Image.fromarray(frame[top:bottom, left:right]).convert("P", palette=Image.Palette.ADAPTIVE)
            if previous is None:
                header, _ = GifImagePlugin.getheader(image, info={"loop": 0})
                fp.write(b"".join(header))
            fp.write(b"".join(GifImagePlugin.getdata(image, offset=(left, top), duration=duration_ms, disposal=1,
                                                     include_color_table=True)))
            previous = frame
        fp.write(b";")  # the GIF trailer


def _changed_box(before: np.ndarray, after: np.ndarray) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) of the pixels that differ; one pixel where none does."""
    changed = np.any(before != after, axis=-1)
    rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
    if not rows.size:
        return 0, 0, 1, 1
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def check_output(path: Path) -> None:
    if path.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--out {path}: give a .gif or .mp4 file")
    if path.suffix == ".mp4" and not has_ffmpeg():
        raise RendererMissing(FFMPEG_HELP)


def render_run(run_dir: Path, out: Path, seed: int | None = None, max_steps: int | None = None,
               stride: int | None = None, fps: float | None = None, size: int = 480, progress: bool = True
               ) -> tuple[Path, float]:
    """Render the run's evaluation policy for one episode (to its end, or `max_steps`) into `out`; returns the
    path and the return. Prints what it renders, then a progress bar of the frames, on stderr.

    seed: the reset seed (default: the run's evaluation seed, seed + 100, as its trajectories use).
    stride: keep every stride-th frame (default: MuJoCo, the smallest keeping the video at <= 30 frames/s of
    simulated time; 2D, the smallest keeping it at <= PLANE_MAX_FRAMES frames). fps: playback rate (default:
    real time for MuJoCo tasks; 30 for 2D tasks, slower for episodes shorter than 2 s)."""
    check_output(out)
    cfg, agent = load_agent(run_dir)
    seed = cfg.seed + 100 if seed is None else seed
    what = f"{cfg.algo.name} on {cfg.env.name} (beta={cfg.beta}, seed {cfg.seed}) from reset seed {seed}"
    if cfg.env.id in PLANE_TASKS:
        env = make_run_env(cfg, seed)
        episode = Episode(agent, env, seed, max_steps)
        positions = np.array([agent_position(env) for _ in episode])
        geometry = task_geometry(env)
        env.close()
        title = f"{cfg.algo.name} β={cfg.beta} · {cfg.env.name} · seed {cfg.seed} · return {episode.total:.1f}"
        last = len(positions) - 1
        steps = frame_steps(last, stride or max(1, math.ceil(last / (PLANE_MAX_FRAMES - 1))))
        fps = fps or min(PLANE_FPS, len(steps) / PLANE_MIN_SECONDS)
        print(f"rendering {what}: {last} steps (episode return {episode.total:.2f}), {len(steps)} frames "
              f"-> {out}", file=sys.stderr)
        frames = plane_frames(positions, geometry, title, size, steps)
        write_video(tqdm(frames, total=len(steps), unit="frame", disable=not progress), out, fps)
        return out, episode.total
    os.environ["MUJOCO_GL"] = gl_backend()  # read when the env opens its renderer, in MujocoCamera
    env = make_run_env(cfg, seed, render_mode="rgb_array")
    try:
        rate = env.metadata["render_fps"]
        stride = stride or max(1, math.ceil(rate / 30))
        camera, episode = MujocoCamera(env, size), Episode(agent, env, seed, max_steps)
        limits = [n for n in (max_steps, env.spec.max_episode_steps if env.spec else None) if n is not None]
        limit = min(limits) if limits else None
        total = None if limit is None else len(frame_steps(limit, stride))  # or fewer: an episode may end early
        print(f"rendering {what}: up to {limit or 'unlimited'} steps, up to {total or 'unlimited'} frames -> {out}",
              file=sys.stderr)
        frames = (camera() for t, last in episode if t % stride == 0 or last)
        write_video(tqdm(frames, total=total, unit="frame", disable=not progress), out, fps or rate / stride)
    finally:
        env.close()
    return out, episode.total


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=command_name("rdr.commands.render", "rdr-render"),
                                description=__doc__.split("\n")[0])
    p.add_argument("run_dir", type=Path, help="a run directory holding result.json and agent.pt or checkpoint.pt")
    p.add_argument("--out", type=Path, required=True, help="FILE.gif or FILE.mp4")
    p.add_argument("--seed", type=int, help="reset seed (default: the run's evaluation seed, seed + 100)")
    p.add_argument("--max-steps", type=int, help="stop after this many steps (default: the episode's end)")
    p.add_argument("--stride", type=int, help="keep every STRIDE-th frame (default: at most 30 per simulated "
                                              f"second; 2D: at most {PLANE_MAX_FRAMES} frames)")
    p.add_argument("--fps", type=float,
                   help="playback frames per second (default: real time; 2D: 30, slower for short episodes)")
    p.add_argument("--size", type=int, default=480, help="frame width and height in pixels")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        path, total = render_run(args.run_dir, args.out, args.seed, args.max_steps, args.stride, args.fps, args.size,
                                 progress=not args.no_progress)
    except (RendererMissing, FileNotFoundError, ValueError, CheckpointRejected) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {path} (episode return {total:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
