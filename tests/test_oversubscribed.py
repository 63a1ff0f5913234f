"""Sixteen jobs at once with launcher=local, threads=1, whatever the cores (two on the project's CI machine): all
complete, none is stopped, and each result equals the same run done alone bit for bit (eval.csv and train.csv,
timing columns aside, the final return and agent.pt). The summed resident memory of the sweep's processes is
sampled while it runs and printed (docs/reliability.md states the figure)."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from helpers import assert_states_equal

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("race")

JOBS = 16
RUN = ["algo=td3", "beta=0", "env=nav2d_v1", "device=cpu", "budget=smoke", "algo.hidden=[8]", "algo.batch_size=8",
       "progress=false", "trajectory_starts=0", "threads=1", f"seed=range(0,{JOBS})"]
TIMING = ["wall_time_s", "env_steps_per_s"]


def tree_rss_bytes(pid: int) -> int:
    """The summed VmRSS of `pid` and every process below it (shared pages counted once per process)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            status = (entry / "status").read_text()
        except OSError:  # ended since it was listed
            continue
        fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
        children.setdefault(int(fields["PPid"]), []).append(int(entry.name))
        rss[int(entry.name)] = int(fields.get("VmRSS", "0 kB").split()[0]) * 1024
    total, stack = 0, [pid]
    while stack:
        current = stack.pop()
        total += rss.get(current, 0)
        stack.extend(children.get(current, []))
    return total


def sweep(root: Path, *launcher: str) -> tuple[subprocess.CompletedProcess, int]:
    """Run the 16-job sweep into `root`; its output and the peak summed RSS of its processes."""
    process = subprocess.Popen([sys.executable, str(ROOT / "launch.py"), "-m", *launcher, *RUN, f"run_root={root}"],
                               cwd=root.parent, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    peak, deadline = 0, time.monotonic() + 900
    while process.poll() is None:
        assert time.monotonic() < deadline, "the sweep did not finish in 15 minutes"
        peak = max(peak, tree_rss_bytes(process.pid))
        time.sleep(0.5)
    out, err = process.communicate()
    return subprocess.CompletedProcess(process.args, process.returncode, out, err), peak


def runs_by_seed(root: Path) -> dict[int, Path]:
    return {json.loads(p.read_text())["seed"]: p.parent for p in root.rglob("result.json")}


def test_sixteen_jobs_at_once_on_few_cores_all_complete_and_equal_each_run_alone(tmp_path):
    (tmp_path / "together").mkdir()
    (tmp_path / "alone").mkdir()
    started = time.monotonic()
    together, peak = sweep(tmp_path / "together", "launcher=local", f"hydra.launcher.n_jobs={JOBS}")
    wall = time.monotonic() - started
    assert together.returncode == 0, together.stderr[-3000:]
    assert f"sweep finished: {JOBS} jobs, {JOBS} completed" in together.stdout
    alone, _ = sweep(tmp_path / "alone")  # the basic launcher: one job after another in one process
    assert alone.returncode == 0, alone.stderr[-3000:]
    print(f"\n{JOBS} jobs at once on {len(os.sched_getaffinity(0))} cores: {wall:.0f} s, peak summed RSS "
          f"{peak / 2**30:.2f} GiB")
    shared, single = runs_by_seed(tmp_path / "together"), runs_by_seed(tmp_path / "alone")
    assert sorted(shared) == sorted(single) == list(range(JOBS))
    for seed, path in shared.items():
        records = [json.loads((p / "result.json").read_text()) for p in (path, single[seed])]
        assert records[0]["status"] == "completed" and len(records[0]["attempts"]) == 1
        assert records[0]["final_return"] == records[1]["final_return"], seed
        for name in ("eval.csv", "train.csv"):
            frames = [pd.read_csv(p / name).drop(columns=TIMING, errors="ignore") for p in (path, single[seed])]
            pd.testing.assert_frame_equal(*frames, check_exact=True)
        assert_states_equal(*(torch.load(p / "agent.pt", weights_only=True) for p in (path, single[seed])))
