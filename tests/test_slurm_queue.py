"""A full queue on the one-node SLURM cluster: one array of many smoke jobs behind array_parallelism=2.

Every job completes; the watchdog asks squeue once per poll, one call naming only the array whatever the job count
(counted by a `squeue` on the sweep's PATH that logs each call, then runs the real one); the dry run's wall-clock
for the same jobs, priced from the completed runs as a dry run is once a run root holds runs of their kind, is
within 2x of the measured one: their training is a fraction of a second, so that is the check of each job's start
(rdr/config/rates.py SLURM_START_S). The dry run before the sweep, priced from the reference table, is printed, not
checked: its rate is HalfCheetah's 256-wide TD3 (borrowed for 2DNav, tagged `*`), far slower than these 8-unit
networks train, so how near it comes depends on the machine's load (docs/reliability.md, "A full queue").

The default is 30 jobs, about two minutes on a 2-core machine; `RDR_QUEUE=200 pytest
tests/test_slurm_queue.py -n 0 -s` runs 200 (a quarter of an hour) and prints the figures of docs/reliability.md.
Without a cluster the test skips, and fails under CI=true (tests/slurm_cluster.py).
"""

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from slurm_cluster import skip_without_cluster

from benchmarks.job_start import JOB, SLURM

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slurm, pytest.mark.xdist_group("slurm"), pytest.mark.usefixtures("slurm_cluster")]
skip_without_cluster()

JOBS = int(os.environ.get("RDR_QUEUE", "30"))
POLL_S = 5.0  # longer than the watchdog's 1 s loop, so that a call per job or per loop would show as short gaps
QUEUE = [*SLURM, "hydra.launcher.array_parallelism=2", f"hydra.launcher.poll_s={POLL_S:g}",
         "hydra.launcher.result_wait_s=3", "hydra.launcher.timeout_min=10", f"seed=range(0,{JOBS})"]
TIMEOUT_S = 120 + 10 * JOBS  # 4-5 s a job at two at a time, with room for a loaded machine
UNITS_S = {"s": 1, "min": 60, "h": 3600}


def launch(run_root: Path, sweep: str, *extra: str, env: dict[str, str] | None = None) -> tuple[str, float]:
    """stdout and wall seconds of `python launch.py -m` of the queue; on a timeout its array is cancelled."""
    command = [sys.executable, str(ROOT / "launch.py"), "-m", *JOB, *QUEUE, f"run_root={run_root}", f"sweep={sweep}",
               *extra]
    start = time.monotonic()
    try:
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT_S,
                              env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})})
    except subprocess.TimeoutExpired as err:
        out = err.stdout.decode() if isinstance(err.stdout, bytes) else err.stdout or ""
        for array in re.findall(r"submitted \d+ jobs? to SLURM as job (\d+)", out):
            subprocess.run(["scancel", array], capture_output=True)
        pytest.fail(f"sweep {sweep} still running after {TIMEOUT_S} s:\n{out[-3000:]}")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-3000:]
    return done.stdout, time.monotonic() - start


def dry_run_s(run_root: Path, sweep: str) -> float:
    """The dry run's wall-clock estimate of the queue, in seconds."""
    out, _ = launch(run_root, sweep, "hydra.sweeper.dry_run=true")
    found = re.search(rf"2 jobs at a time: {JOBS} to run, about ([\d.,]+) (s|min|h) wall-clock", out)
    assert found, out[-3000:]
    return float(found.group(1).replace(",", "")) * UNITS_S[found.group(2)]


def counting_squeue(folder: Path) -> Path:
    """A `squeue` in `folder` that appends its time and arguments to folder/calls, then runs the real one."""
    real, calls = shutil.which("squeue"), folder / "calls"
    folder.mkdir()
    shim = folder / "squeue"
    shim.write_text(f'#!/bin/sh\necho "$(date +%s.%N) $*" >> {calls}\nexec {real} "$@"\n')
    shim.chmod(0o755)
    return calls


def test_a_full_queue_completes_with_one_squeue_call_per_poll_within_2x_of_the_dry_runs_wall_clock(tmp_path):
    before = dry_run_s(tmp_path, "queue")  # a fresh run root: reference rates
    calls = counting_squeue(tmp_path / "bin")
    out, wall = launch(tmp_path, "queue", env={"PATH": f"{calls.parent}:{os.environ['PATH']}"})
    assert f"sweep finished: {JOBS} jobs, {JOBS} completed" in out, out[-3000:]
    (array,) = re.findall(rf"submitted {JOBS} jobs to SLURM as job (\d+)", out)

    polls = [line.split(" ", 1) for line in calls.read_text().splitlines() if "--format=%i|%T|%r" in line]
    assert polls and all(args.endswith(f" --jobs={array}") for _, args in polls), polls  # the array, no job ids
    times = [float(t) for t, _ in polls]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert min(gaps, default=POLL_S) >= POLL_S - 0.1, gaps  # one call a poll, whatever the job count

    after = dry_run_s(tmp_path, "again")  # the same jobs in another sweep: priced from the completed runs
    print(f"\n{JOBS} jobs, 2 at a time: {wall:.0f} s; dry run before {before:.0f} s ({wall / before:.2f}x), after "
          f"{after:.0f} s ({wall / after:.2f}x); {len(polls)} squeue calls over {times[-1] - times[0]:.0f} s with "
          f"poll_s={POLL_S:g}, each --jobs={array}")
    assert after / 2 <= wall <= 2 * after, (wall, after)
