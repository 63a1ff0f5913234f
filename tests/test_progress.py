"""Live sweep progress (rdr/commands/sweep_progress.py): the ledger's count, each job's status line, and a real joblib
sweep whose workers print the lines."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from hydra.core.utils import JobReturn, JobStatus

from rdr.commands import sweep_progress

ROOT = Path(__file__).resolve().parents[1]


def test_the_ledger_counts_finished_jobs_against_the_sweeps_total(tmp_path):
    sweep_progress.start(tmp_path, 3)
    assert sweep_progress.record(tmp_path, {"status": "completed"}) == (1, 3)
    assert sweep_progress.record(tmp_path, {"status": "failed"}) == (2, 3)
    sweep_progress.start(tmp_path, 2)  # a new launch of the sweep counts from zero
    assert sweep_progress.record(tmp_path, {"status": "skipped"}) == (1, 2)


def test_without_the_platforms_sweeper_the_total_is_unknown(tmp_path):
    assert sweep_progress.record(tmp_path, {"status": "completed"}) == (1, None)
    assert sweep_progress.job_line(1, None, "completed", -0.2844, 41.2, Path("runs/x")) == (
        "[1/?] completed   final return -0.284  wall 41s  runs/x")


def job(status: JobStatus) -> JobReturn:
    ret = JobReturn()
    ret.status = status
    return ret


def write_result(run_dir: Path, status: str, started_at: str, final_return=None) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "result.json").write_text(json.dumps({"status": status, "started_at": started_at,
                                                     "final_return": final_return}))


def test_each_jobs_status_comes_from_its_result_and_its_start(tmp_path):
    started = 1_800_000_000.0  # 2027-01-15T08:00:00+00:00
    write_result(tmp_path / "new", "completed", "2027-01-15T08:00:05+00:00", -0.5)
    assert sweep_progress.outcome(tmp_path / "new", job(JobStatus.COMPLETED), started) == ("completed", -0.5)
    write_result(tmp_path / "old", "completed", "2027-01-14T08:00:00+00:00", -0.7)
    assert sweep_progress.outcome(tmp_path / "old", job(JobStatus.COMPLETED), started) == ("skipped", -0.7)
    write_result(tmp_path / "nan", "diverged", "2027-01-15T08:00:00+00:00")
    assert sweep_progress.outcome(tmp_path / "nan", job(JobStatus.FAILED), started) == ("diverged", None)
    # The job failed before training: the directory holds another config's run, or none at all.
    assert sweep_progress.outcome(tmp_path / "old", job(JobStatus.FAILED), started) == ("refused", None)
    assert sweep_progress.outcome(tmp_path / "none", job(JobStatus.FAILED), started) == ("refused", None)


def test_a_joblib_sweep_prints_one_line_per_job_from_its_workers_and_writes_one_event_file_each(tmp_path):
    args = ["-m", "launcher=local", "hydra.launcher.n_jobs=2", "seed=0,1", "budget=smoke", "budget.total_steps=200",
            "env.max_episode_steps=50", "algo.hidden=[8]", "algo.batch_size=8", "logger=[csv,tensorboard]",
            f"run_root={tmp_path}", "progress=false"]
    done = subprocess.run([sys.executable, str(ROOT / "launch.py"), *args], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    lines = re.findall(r"^\[(\d)/2\] completed +final return (\S+)  wall \d+s  (.+)$", done.stdout, re.M)
    assert sorted(n for n, _, _ in lines) == ["1", "2"], done.stdout
    for _, final, run_dir in lines:
        record = json.loads((tmp_path / run_dir / "result.json").read_text())
        assert final == f"{record['final_return']:.3f}" and record["torch_threads"] == 1
        assert len(list((tmp_path / run_dir).glob("events.out.tfevents.*"))) == 1
    assert {Path(r).name for _, _, r in lines} == {"seed0", "seed1"}
    assert "sweep finished: 2 jobs, 2 completed" in done.stdout
