"""A job's start: what a job costs outside its training loop (rdr/config/rates.py PROCESS_START_S, SLURM_START_S).

    python -m benchmarks.job_start                        # 5 fresh processes, then a 9-job SLURM array one at a time
    python -m benchmarks.job_start --rounds 5 --slurm-jobs 0   # without a cluster

Each job is a smoke-budget TD3 run on 2DNav-v1 with tiny networks, whose training loop takes a fraction of a
second, so that the job is nearly all start. `process`: `python launch.py ...` of one job in a fresh process, as
submitit starts every job; its wall time from the command to its exit less the run's training wall time
(result.json `wall_time_s`, the loop from its first step to its last). `slurm`: one array of the same jobs through
launcher=slurm with array_parallelism=1, one job after the other: the time between two jobs' result pickles is
one whole job (SLURM starting it, submitit's wrapper, the process, its training, its writes), less its training.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import REPO, fmt, load, stats

JOB = ["algo=td3", "beta=0", "env=nav2d_v1", "algo.hidden=[8]", "algo.batch_size=8", "budget=smoke",
       "trajectory_starts=0", "device=cpu", "threads=1", "progress=false"]
SLURM = ["launcher=slurm", "hydra.launcher.partition=debug", "hydra.launcher.cpus_per_task=1",
         "hydra.launcher.mem_gb=1", "hydra.launcher.poll_s=1", "hydra.launcher.array_parallelism=1"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def launch(args: list[str]) -> float:
    """Wall seconds of `python launch.py args`."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "launch.py", *args], cwd=REPO, env=ENV, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"launch.py {' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return time.perf_counter() - start


def training_s(run_root: Path, seed: int) -> float:
    (result,) = run_root.rglob(f"seed{seed}/result.json")
    return json.loads(result.read_text())["wall_time_s"]


def process_starts(root: Path, rounds: int) -> list[float]:
    return [launch([*JOB, f"seed={seed}", f"run_root={root}", "sweep=process"]) - training_s(root / "process", seed)
            for seed in range(rounds)]


def slurm_starts(root: Path, jobs: int) -> list[float]:
    """Per job after the first: the time since the previous job's result pickle, less its own training."""
    launch(["-m", *JOB, *SLURM, f"seed=range(0,{jobs})", f"run_root={root}", "sweep=slurm"])
    folder = root / "slurm" / ".submitit"
    (array,) = [p.name.removesuffix("_0") for p in folder.glob("*_0")]  # the array's first task: ARRAY_0
    ends = [(folder / f"{array}_{i}" / f"{array}_{i}_0_result.pkl").stat().st_mtime for i in range(jobs)]
    return [ends[i] - ends[i - 1] - training_s(root / "slurm", i) for i in range(1, jobs)]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=5, help="fresh processes")
    p.add_argument("--slurm-jobs", type=int, default=9, help="jobs of the SLURM array (0: no cluster)")
    args = p.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="rdr-job-start-"))
    print(f"load average {load()}; run roots under {root}", flush=True)
    starts = {"process": process_starts(root, args.rounds)}
    if args.slurm_jobs > 1:
        starts["slurm"] = slurm_starts(root, args.slurm_jobs)
    for name, values in starts.items():
        print(f"  {name:8s} {fmt(stats(values))} s outside training per job  {[round(v, 2) for v in values]}")
    print(f"load average at the end {load()}")


if __name__ == "__main__":
    main()
