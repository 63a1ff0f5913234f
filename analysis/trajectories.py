"""Pictures of behaviour: where each actor of a run goes, from the run's trajectories/step<STEP>.npz alone.

One panel per run, one colour per actor, the evaluation policy black and dashed; thick lines start at the
task's start state, thin ones at its perturbed starts. Navigation tasks are drawn in the plane with the
goal and obstacles to scale; locomotion tasks as x position over time. A baseline (beta = 0) and its RDR
runs (beta > 0) of the same algorithm, task and seed share a row, and all panels of one task share
their axes limits, so the runs compare at a glance. Files: docs/behaviour.md.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from analysis.figures import save_figure
from analysis.grids import env_label, method_label
from analysis.layout import new_figure
from analysis.runs import find_run_dirs
from rdr.storage.digests import NotAsWritten, completed_run_problems, read_npz
from rdr.storage.records import RESULT, read_record

FORMAT_VERSION = 1  # of rdr/recording/trajectory_log.py's files
TRAJECTORY_DIR = "trajectories"
_STEP_FILE = re.compile(r"step(\d+)\.npz")
_MARGIN = 0.06  # of the data range, around the drawn area


@dataclass(frozen=True)
class RunTrajectories:
    """One run's recorded trajectories with the labels of its result.json."""

    path: Path
    algo: str
    env: str
    beta: float
    n_actors: int
    seed: int
    step: int
    positions: np.ndarray  # [starts, policies, T + 1, P], NaN after the episode's end
    lengths: np.ndarray  # [starts, policies] steps taken
    returns: np.ndarray  # [starts, policies]
    labels: list[str]  # the policies: actors, then the evaluation policy
    geometry: dict | None  # goal, obstacles, bounds of a navigation task; None for locomotion

    @property
    def group(self) -> tuple[str, str, int, int]:
        """Runs that differ only in beta: drawn side by side."""
        return (self.env, self.algo, self.n_actors, self.seed)

    @property
    def title(self) -> str:
        return f"{method_label(self.algo, self.beta)} (β={self.beta:g}) · {env_label(self.env)} · seed {self.seed}"


def trajectory_steps(run_dir: Path) -> list[int]:
    """The evaluation steps at which trajectories were recorded, ascending."""
    folder = Path(run_dir) / TRAJECTORY_DIR
    found = [_STEP_FILE.fullmatch(p.name) for p in folder.glob("step*.npz")] if folder.is_dir() else []
    return sorted(int(m.group(1)) for m in found if m)


def load_run(run_dir: Path, step: int | None = None) -> RunTrajectories:
    """The run's trajectories at `step` (None: the latest recorded)."""
    steps = trajectory_steps(run_dir)
    if not steps:
        raise FileNotFoundError(f"{run_dir} has no {TRAJECTORY_DIR}/step<STEP>.npz")
    if step is None:
        step = steps[-1]
    elif step not in steps:
        raise FileNotFoundError(f"{run_dir} has no trajectories at step {step}; recorded: {steps}")
    result = read_record(run_dir / RESULT)
    if result.status == "completed":  # a vouched file deleted would silently make an earlier step the latest
        vouched = [name for name in result.files or {} if name.startswith(f"{TRAJECTORY_DIR}/")]
        damaged = completed_run_problems(run_dir, result, only=vouched) if vouched else []
        if damaged:
            raise NotAsWritten(damaged[0])
    npz = read_npz(run_dir / TRAJECTORY_DIR / f"step{step}.npz")
    if int(npz["format"]) != FORMAT_VERSION:
        raise ValueError(f"{run_dir}: trajectory format {int(npz['format'])}, this code reads {FORMAT_VERSION}")
    return RunTrajectories(
        path=run_dir, algo=str(result.algo), env=str(result.env), beta=float(result.beta),
        n_actors=int(result.n_actors), seed=int(result.seed), step=int(npz["step"]),
        positions=npz["positions"], lengths=npz["lengths"], returns=npz["returns"],
        labels=[str(s) for s in npz["labels"]], geometry=json.loads(str(npz["geometry"])),
    )


def arrange(runs: Sequence[RunTrajectories]) -> list[list[RunTrajectories]]:
    """Rows of runs that differ only in beta, each row ordered by beta (the baseline first)."""
    rows: dict[tuple, list[RunTrajectories]] = {}
    for run in sorted(runs, key=lambda r: (r.group, r.beta)):
        rows.setdefault(run.group, []).append(run)
    return list(rows.values())


def policy_colors(n_actors: int) -> list:
    cmap = colormaps["tab10" if n_actors <= 10 else "viridis"]
    return [cmap(i if n_actors <= 10 else i / max(n_actors - 1, 1)) for i in range(n_actors)]


def draw_task(ax: Axes, geometry: dict) -> None:
    """Goal, obstacles, the arm's reach and the position bounds, to scale; the goal also gets a marker,
    since a 0.01-box is invisible at the scale of a 1-unit task."""
    gx, gy = geometry["goal"]
    size = geometry["goal_size"]
    if geometry["goal_shape"] == "box":
        ax.add_patch(Rectangle((gx - size, gy - size), 2 * size, 2 * size, color="tab:green", zorder=3))
    else:
        ax.add_patch(Circle((gx, gy), size, color="tab:green", zorder=3))
    ax.scatter([gx], [gy], marker="*", s=160, facecolor="none", edgecolor="darkgreen", zorder=5, label="goal")
    for cx, cy, r in geometry["obstacles"]:
        ax.add_patch(Circle((cx, cy), r, facecolor="0.75", edgecolor="0.4", zorder=1))
    if "reach" in geometry:
        ax.add_patch(Circle((0.0, 0.0), geometry["reach"], fill=False, linestyle=":", edgecolor="0.5"))
    if geometry["bounds"] is not None:
        (x0, x1), (y0, y1) = geometry["bounds"]
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, linestyle="--", edgecolor="0.5"))


def _line_style(run: RunTrajectories, p: int, s: int) -> dict:
    """Actor p in its colour, the evaluation policy black and dashed; thick and labelled from the nominal
    start (s = 0), thin and faint from the perturbed ones."""
    nominal = s == 0
    color, style, width = (policy_colors(run.n_actors)[p], "-", 1.6) if p < run.n_actors else ("black", "--", 2.0)
    label = f"{run.labels[p]} ({run.returns[0, p]:.1f})" if nominal else None
    return {"color": color, "linestyle": style, "linewidth": width if nominal else 0.7,
            "alpha": 1.0 if nominal else 0.45, "label": label}


def _draw_plane(ax: Axes, run: RunTrajectories) -> None:
    draw_task(ax, run.geometry)
    n_starts, n_policies = run.lengths.shape
    for p in range(n_policies):
        for s in range(n_starts):
            xy = run.positions[s, p]
            style = _line_style(run, p, s)
            ax.plot(xy[:, 0], xy[:, 1], **style)
            end = xy[run.lengths[s, p]]
            ax.scatter([end[0]], [end[1]], s=12, color=style["color"], zorder=4)
    starts = run.positions[:, 0, 0]
    ax.scatter(starts[1:, 0], starts[1:, 1], s=14, color="0.3", marker="o", zorder=4)
    ax.scatter(starts[:1, 0], starts[:1, 1], s=50, facecolor="none", edgecolor="black", marker="s", zorder=4,
               label="start")
    ax.set_aspect("equal", adjustable="box")  # to scale; "box" keeps the shared limits as set
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def _draw_time(ax: Axes, run: RunTrajectories) -> None:
    n_starts, n_policies = run.lengths.shape
    steps = np.arange(run.positions.shape[2])
    for p in range(n_policies):
        for s in range(n_starts):
            ax.plot(steps, run.positions[s, p, :, 0], **_line_style(run, p, s))
    ax.set_xlabel("environment step of the episode")
    ax.set_ylabel("x position")


def task_points(geometry: dict) -> np.ndarray:
    """Points [K, 2] that a view of the task must contain: start, goal, the obstacles' and the reach's extent."""
    points = [geometry["start"], geometry["goal"]]
    for cx, cy, r in geometry["obstacles"]:
        points += [(cx - r, cy - r), (cx + r, cy + r)]
    if "reach" in geometry:
        points += [(-geometry["reach"],) * 2, (geometry["reach"],) * 2]
    return np.asarray(points, dtype=float)


def padded_limits(points: np.ndarray) -> np.ndarray:
    """[[x0, y0], [x1, y1]] around the finite points [K, 2], with a margin."""
    low, high = np.nanmin(points, axis=0), np.nanmax(points, axis=0)
    span = np.maximum(high - low, 1e-3)
    return np.array([low - _MARGIN * span, high + _MARGIN * span])


def _extent_points(run: RunTrajectories) -> np.ndarray:
    if run.geometry is None:  # x over time
        x = run.positions[..., 0]
        return np.array([[0.0, np.nanmin(x)], [run.lengths.max(), np.nanmax(x)]])
    return np.concatenate([run.positions[..., :2].reshape(-1, 2), task_points(run.geometry)])


def trajectory_figure(runs: Sequence[RunTrajectories]) -> Figure:
    """One panel per run, runs that differ only in beta side by side; one task, one set of axes limits."""
    if not runs:
        raise ValueError("no runs to draw")
    rows = arrange(runs)
    n_cols = max(len(row) for row in rows)
    fig = new_figure(4.4 * n_cols, 4.0 * len(rows))
    axes = fig.subplots(len(rows), n_cols, squeeze=False)
    points: dict[str, list[np.ndarray]] = {}
    for run in runs:
        points.setdefault(run.env, []).append(_extent_points(run))
    limits = {env: padded_limits(np.concatenate(p)) for env, p in points.items()}
    for i, row in enumerate(rows):
        for j in range(n_cols):
            ax = axes[i][j]
            if j >= len(row):
                ax.set_visible(False)
                continue
            run = row[j]
            (_draw_plane if run.geometry else _draw_time)(ax, run)
            (x0, y0), (x1, y1) = limits[run.env]
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.set_title(f"{run.title}\nstep {run.step:,}", fontsize=9)
            ax.legend(fontsize=6, loc="best")
    return fig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", type=Path, help="run directories or sweep roots, searched at any depth")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--step", type=int, help="the evaluation step to draw (default: each run's latest)")
    parser.add_argument("--name", default="trajectories", help="file stem: NAME.png and NAME.pdf")


def run(args: argparse.Namespace) -> int:
    """Draw every run under args.runs that holds trajectories; 1 with a message if none does."""
    dirs = [d for d in find_run_dirs(args.runs) if trajectory_steps(d)]
    if not dirs:
        print(f"error: no run directory under {', '.join(map(str, args.runs))} holds {TRAJECTORY_DIR}/step*.npz",
              file=sys.stderr)
        return 1
    try:
        runs = [load_run(d, args.step) for d in dirs]
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for path in save_figure(trajectory_figure(runs), args.out, args.name):
        print(f"wrote {path}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m analysis trajectories", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
