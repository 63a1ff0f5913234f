"""The horizon calibration of the navigation tasks (docs/calibration.md): train TD3 (and DARC once) at H = 1000 and
H = 100, then roll each trained policy out once more at both horizons.

    python benchmarks/horizon_calibration.py train --run-root runs     # 9 runs one after another (about an hour)
    python benchmarks/horizon_calibration.py probe --run-root runs     # each run's policy at H = 100 and 1000

`train` runs, through launch.py, the commands docs/calibration.md lists, skipping those already completed (a rerun
resumes); `probe` prints, per run and horizon, the deterministic evaluation policy's return, episode length,
whether it ended terminal and its final distance to the goal (rdr.setup.loading.load_agent, rdr.envs.make_env).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

from rdr.envs import agent_position, make_env
from rdr.setup.loading import load_agent
from rdr.storage.records import run_dirs_under

ROOT = Path(__file__).resolve().parents[1]
SWEEP = "calib"
TASKS = ("nav2d_v1", "reacher_nav", "nav2d_v2", "ant_nav")
HORIZONS = (1000, 100)
COMMON = ["beta=0", "budget=short", "budget.total_steps=10000", "budget.start_steps=2000", "budget.eval_every=1000",
          "budget.eval_episodes=1", "budget.final_window=3000", "budget.checkpoint_every=10000", "seed=0", "threads=1",
          "progress=false", f"sweep={SWEEP}"]
DARC = ["algo=darc", "env=reacher_nav", "env.max_episode_steps=1000", "budget.total_steps=6000",
        "budget.final_window=2000", "budget.checkpoint_every=6000"]


def runs() -> list[list[str]]:
    """The calibration's launch.py overrides: TD3 on every task at both horizons, then DARC on ReacherNav."""
    td3 = [["algo=td3", f"env={task}", f"env.max_episode_steps={h}"] for task in TASKS for h in HORIZONS]
    return [[*COMMON, *run] for run in td3] + [[*COMMON, *DARC]]


def train(run_root: Path) -> None:
    for overrides in runs():
        command = [sys.executable, str(ROOT / "launch.py"), *overrides, f"run_root={run_root}"]
        print(" ".join(command[1:]), flush=True)
        subprocess.run(command, check=True)


def rollout(run_dir: Path, horizon: int) -> tuple[float, int, bool, float]:
    """(return, episode length, terminal, final distance to the goal) of one deterministic episode."""
    cfg, agent = load_agent(run_dir)
    env = make_env(cfg.env.id, cfg.seed + 100, horizon, cfg.env.task_mode, **cfg.env.kwargs)
    obs, _ = env.reset(seed=cfg.seed + 100)
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, _ = env.step(agent.eval_act(obs))
        total, steps = total + float(reward), steps + 1
    distance = float(np.linalg.norm(agent_position(env) - np.asarray(env.unwrapped.goal)))
    env.close()
    return total, steps, terminated, distance


def probe(run_root: Path) -> None:
    print("| run | evaluated at H | return | episode length | terminal | final distance to goal |")
    print("|---|---|---|---|---|---|")
    for run_dir in sorted(run_dirs_under([run_root / SWEEP])):
        for horizon in (100, 1000):
            total, steps, terminal, distance = rollout(run_dir, horizon)
            print(f"| {run_dir.relative_to(run_root)} | {horizon} | {total:.2f} | {steps} | "
                  f"{'yes' if terminal else 'no'} | {distance:.4f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("step", choices=("train", "probe"))
    parser.add_argument("--run-root", type=Path, default=Path("runs"))
    args = parser.parse_args()
    (train if args.step == "train" else probe)(args.run_root.absolute())


if __name__ == "__main__":
    main()
