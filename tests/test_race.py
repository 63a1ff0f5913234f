"""The same sweep started twice at once (two terminals, launcher=local), with the analysis reading it meanwhile.

Real processes: two `launch.py -m launcher=local` of one sweep start together, and `analysis status` and `summary`
read the sweep again and again while they run. Every run must train exactly once (one attempt in its record, and
the results the analysis reads whole), each sweep must end with its own closing count, and the one that found a
run held by the other must name it; the analysis must never fail on a record or a row being written.
"""

import contextlib
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from analysis.cli import main as analysis_main
from analysis.runs import NoRunsError, load_runs

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("race")

SEEDS = (0, 1, 2)
SWEEP = ["-m", "launcher=local", "hydra.launcher.n_jobs=2", f"seed={','.join(map(str, SEEDS))}", "algo=td3",
         "beta=0", "env=nav2d_v1", "device=cpu", "budget=smoke", "budget.total_steps=600", "budget.start_steps=100",
         "budget.eval_every=100", "budget.final_window=200", "budget.log_every=20", "algo.hidden=[8]",
         "algo.batch_size=8", "progress=false", "trajectory_starts=0"]


def quiet_analysis(*args: str) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return analysis_main(list(args))


def test_the_same_sweep_started_twice_trains_each_run_once_and_the_analysis_reads_it_meanwhile(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, str(ROOT / "launch.py"), *SWEEP, f"run_root={tmp_path}"]
    sweeps = [subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True) for _ in range(2)]
    reads = 0
    deadline = time.monotonic() + 600
    while any(sweep.poll() is None for sweep in sweeps):
        assert time.monotonic() < deadline, "the sweeps did not finish in 10 minutes"
        with contextlib.suppress(NoRunsError):  # no run directory yet
            runset = load_runs([tmp_path])
            assert runset.skipped == [], runset.skipped  # a record or a log read while it is written
            assert [w for w in runset.warnings if "torn" not in w] == []  # a row being appended is left out
            for command_name in ("status", "summary"):
                assert quiet_analysis(command_name, str(tmp_path)) in (0, 1)
            reads += 1
    outputs = [sweep.communicate(timeout=60) for sweep in sweeps]
    assert reads >= 3  # the analysis read the sweep while it ran
    records = [json.loads(p.read_text()) for p in sorted(tmp_path.rglob("result.json"))]
    assert sorted(r["seed"] for r in records) == list(SEEDS) and {r["status"] for r in records} == {"completed"}
    assert [len(r["attempts"]) for r in records] == [1, 1, 1]  # each trained once
    runset = load_runs([tmp_path])
    assert runset.skipped == [] and runset.warnings == [] and len(runset.runs) == len(SEEDS)
    counts = []
    for (out, err), sweep in zip(outputs, sweeps):
        (closing,) = [line for line in out.splitlines() if line.startswith("sweep finished:")]
        assert closing.startswith(f"sweep finished: {len(SEEDS)} jobs"), closing  # its own jobs, not the other's
        counts.append(closing)
        # a job that found its run held by the other sweep is refused, never counted as that run's status
        assert {part.split()[1] for part in closing.split(", ")[1:]} <= {"completed", "refused", "skipped"}, closing
        refused = [line for line in out.splitlines() if line.split()[1:2] == ["refused"]]
        if refused:  # it found runs the other sweep held: each named, and the launch ends with the refusal
            assert sweep.returncode == 1 and "is being run by another process right now" in err
            held = {line.split()[-1] for line in refused}  # run directories, shown relative to the working directory
            assert all((tmp_path / run).is_dir() and run.startswith("default/") for run in held), refused
        else:
            assert sweep.returncode == 0, err[-2000:]
    trained = sum(int(part.split()[0]) for closing in counts for part in closing.split(", ")[1:]
                  if part.endswith("completed"))
    assert trained == len(SEEDS), counts  # between the two sweeps, every run trained once
