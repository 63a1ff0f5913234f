"""Crash safety: a run killed at any point resumes to exactly the uninterrupted result (on CPU);
preemption signals checkpoint first; a failed checkpoint write leaves the previous one intact."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch

import rdr.loop.train as train
import rdr.run.lifecycle as lifecycle
import rdr.run.signals as signals
import rdr.storage.buffer
from rdr.run.outcomes import StorageFailed
from rdr.storage import checkpoint

ROOT = Path(__file__).resolve().parents[1]
TIMING = ["wall_time_s", "env_steps_per_s"]
# 2DNav-v2 with 80-step episodes: checkpoints (every 130 steps) fall mid-episode.
RUN = ["env=nav2d_v2", "env.max_episode_steps=80", "budget=smoke", "budget.total_steps=650", "budget.start_steps=100",
       "budget.eval_every=130", "budget.final_window=260", "budget.eval_episodes=1", "budget.checkpoint_every=130",
       "algo.hidden=[32,32]", "algo.batch_size=32", "threads=1", "progress=false"]


def launch(run_root: Path, *extra: str) -> subprocess.Popen:
    # SIGINT as a terminal's foreground job has it, even where this process was started with it ignored
    return subprocess.Popen([sys.executable, str(ROOT / "launch.py"), *RUN, f"run_root={run_root}", *extra],
                            cwd=run_root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def run_dir(run_root: Path) -> Path:
    """The run's directory: the overrides in RUN other than the task and runtime-only keys become one segment."""
    runtime = ("env", "budget", "threads", "progress", "budget.checkpoint_every")
    extra = ",".join(sorted(o for o in RUN if o.split("=")[0] not in runtime))
    return run_root / "default" / "smoke" / "darc" / "nav2d_v2" / "beta0.001-n2" / extra / "seed0"


def wait_for_checkpoint(path: Path, proc: subprocess.Popen, timeout: float = 300) -> None:
    deadline = time.time() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline, "no checkpoint appeared"
        time.sleep(0.05)


def read_eval(path: Path) -> pd.DataFrame:
    return pd.read_csv(path / "eval.csv").drop(columns=TIMING)


def assert_attempts(record: dict, first_status: str) -> None:
    """result.json keeps both attempts; its top-level wall time and rate are their sums (rdr/storage/attempts.py)."""
    first, second = record["attempts"]
    assert record["restarts"] == 1 and (first["status"], second["status"]) == (first_status, "completed")
    assert first["start_step"] == 0 and first["steps"] >= 130  # a dead attempt keeps its last evaluation
    assert second["start_step"] == record["resumed_from"]["step"] and second["steps"] == 650
    walls = [first["wall_time_s"], second["wall_time_s"]]
    assert min(walls) > 0 and record["wall_time_s"] == pytest.approx(sum(walls))
    ran = first["steps"] + 650 - second["start_step"]
    assert record["env_steps_per_s"] == pytest.approx(ran / sum(walls))
    assert second["env_steps_per_s"] == pytest.approx((650 - second["start_step"]) / walls[1])


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("whole")
    proc = launch(root)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-2000:]
    return run_dir(root)


def test_sigkill_after_a_checkpoint_then_rerun_equals_the_uninterrupted_run(uninterrupted, tmp_path):
    proc = launch(tmp_path)
    wait_for_checkpoint(run_dir(tmp_path) / "checkpoint.pt", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert json.loads((run_dir(tmp_path) / "result.json").read_text())["status"] == "running"
    resumed = launch(tmp_path)
    out, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err[-2000:]
    assert "resuming" in out
    pd.testing.assert_frame_equal(read_eval(uninterrupted), read_eval(run_dir(tmp_path)))
    pd.testing.assert_frame_equal(pd.read_csv(uninterrupted / "train.csv"),
                                  pd.read_csv(run_dir(tmp_path) / "train.csv"))
    assert not (run_dir(tmp_path) / "checkpoint.pt").exists() and (run_dir(tmp_path) / "agent.pt").exists()
    assert_attempts(json.loads((run_dir(tmp_path) / "result.json").read_text()), "lost")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_preemption_signal_or_ctrl_c_checkpoints_at_its_step_then_exits_and_the_rerun_resumes(uninterrupted, tmp_path,
                                                                                               signum):
    proc = launch(tmp_path)
    wait_for_checkpoint(run_dir(tmp_path) / "checkpoint.pt", proc)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signum and "Traceback" not in out + err, err[-2000:]
    record = json.loads((run_dir(tmp_path) / "result.json").read_text())
    assert record["status"] == "interrupted" and signal.Signals(signum).name in record["error"]
    step = record["steps"]  # the step the signal arrived at: the checkpoint is taken there, not at the last cadence
    assert checkpoint.peek_step(run_dir(tmp_path) / "checkpoint.pt") == step
    assert f"at step {step}; checkpoint saved: rerun the same command to resume {run_dir(tmp_path)}" in out
    resumed = launch(tmp_path)
    out, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err[-2000:]
    pd.testing.assert_frame_equal(read_eval(uninterrupted), read_eval(run_dir(tmp_path)))
    resumed_record = json.loads((run_dir(tmp_path) / "result.json").read_text())
    assert_attempts(resumed_record, "interrupted")
    assert resumed_record["attempts"][0]["steps"] == resumed_record["resumed_from"]["step"]  # stopped at its checkpoint


def test_a_run_stopped_before_its_first_train_row_resumes_without_a_warning(tiny, tmp_path, monkeypatch, capsys):
    original = train.Trainer.log_eval

    def preempt_at_100(self, *args):  # learning starts after step 100: train.csv has no row yet
        original(self, *args)
        if self.progress.step == 100:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(train.Trainer, "log_eval", preempt_at_100)
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with pytest.raises(SystemExit):
            lifecycle.run(lifecycle.to_config(tiny()), tmp_path)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert checkpoint.peek_step(tmp_path / "checkpoint.pt") == 100 and not (tmp_path / "train.csv").exists()
    monkeypatch.setattr(train.Trainer, "log_eval", original)
    capsys.readouterr()
    lifecycle.run(lifecycle.to_config(tiny()), tmp_path)
    out, err = capsys.readouterr()
    assert f"resuming {tmp_path} from step 100" in out and "warning" not in err + out, err
    record = json.loads((tmp_path / "result.json").read_text())
    assert record["status"] == "completed" and record["resumed_from"]["repaired"] == []


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2, signal.SIGINT])
def test_every_preemption_signal_and_ctrl_c_waits_for_the_step_to_end(signum, monkeypatch):
    """The signals the subprocess test above does not send take the same path: a flag the loop acts on."""
    before = signal.getsignal(signum)
    with signals.PreemptionGuard() as guard:
        os.kill(os.getpid(), signum)
        assert guard.signal == signum  # noted, nothing raised: the checkpoint waits for the end of the step
    assert signal.getsignal(signum) == before


def test_a_second_ctrl_c_stops_the_run_at_once_and_records_it_interrupted(tiny, tmp_path, monkeypatch, capsys):
    original = train.Trainer.log_eval

    def two_ctrl_c(self, *args):  # both arrive during the evaluation at step 200, before the step ends
        original(self, *args)
        if self.progress.step == 200:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(train.Trainer, "log_eval", two_ctrl_c)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
    try:
        with pytest.raises(signals.RunInterrupted):
            lifecycle.run(lifecycle.to_config(tiny("keep_checkpoint=true")), tmp_path)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the guard put it back
    finally:
        signal.signal(signal.SIGINT, previous)
    record = json.loads((tmp_path / "result.json").read_text())
    assert record["status"] == "interrupted" and record["steps"] == 200
    assert record["error"] == "stopped at once by Ctrl-C at step 200; the last checkpoint is step 100"
    out = capsys.readouterr().out
    assert f"stopped at once at step 200 by a second Ctrl-C: rerun the same command to resume {tmp_path} " \
           "from its last checkpoint (step 100)" in out
    assert checkpoint.peek_step(tmp_path / "checkpoint.pt") == 100  # the second Ctrl-C came before the save


def test_incremental_checkpoints_write_only_the_changed_replay_chunks(tiny, tmp_path, monkeypatch):
    monkeypatch.setattr(rdr.storage.buffer, "CHUNK", 64)
    written = []
    original = rdr.storage.buffer.atomic_write_bytes
    monkeypatch.setattr(rdr.storage.buffer, "atomic_write_bytes", lambda path, *a, **k: (written.append(path.name),
                                                                                 original(path, *a, **k)))
    cfg = lifecycle.to_config(tiny("keep_checkpoint=true"))
    lifecycle.run(cfg, tmp_path)
    # 300 steps, checkpoints at 100 and 200: chunks 0-1 (rows 0-99), then 1-3 (rows 64-199); never all again.
    assert written == ["chunk00000.v1.pt", "chunk00001.v1.pt", "chunk00001.v2.pt", "chunk00002.v2.pt",
                       "chunk00003.v2.pt"]
    newest, _ = checkpoint.read(tmp_path / "checkpoint.pt")
    previous, _ = checkpoint.read(tmp_path / "checkpoint.prev.pt")
    assert (newest["step"], previous["step"]) == (200, 100)
    # the previous checkpoint keeps the chunk the newest replaced, until the next checkpoint is verified
    kept = {e["file"] for m in (newest, previous) for e in m["replay"]["chunks"].values()}
    assert sorted(os.listdir(tmp_path / "replay")) == sorted(kept) == sorted({*written})
    assert [e["rows"] for e in newest["replay"]["chunks"].values()] == [64, 64, 64, 8]


@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), OSError(30, "Read-only file system")])
def test_a_failed_checkpoint_write_keeps_the_previous_checkpoint(tiny, tmp_path, monkeypatch, error):
    """A full disk, or a directory that became read-only (injected: root, as in CI, ignores permissions)."""
    cfg = lifecycle.to_config(tiny("keep_checkpoint=true", "budget.checkpoint_every=100"))
    calls = {"n": 0}
    original = train.checkpoint.write

    def fail_on_second(*args):
        calls["n"] += 1
        if calls["n"] == 2:
            raise error
        original(*args)

    monkeypatch.setattr(train.checkpoint, "write", fail_on_second)
    with pytest.raises(StorageFailed, match=f"(?s)at step 200 .*{error.strerror}; the previous checkpoint "
                                                      "is intact.*records the run as failed.*rerun the same command"):
        lifecycle.run(cfg, tmp_path)
    record = json.loads((tmp_path / "result.json").read_text())
    assert record["status"] == "failed" and error.strerror in record["error"]
    assert checkpoint.read(tmp_path / "checkpoint.pt")[0]["step"] == 100
    monkeypatch.setattr(train.checkpoint, "write", original)
    lifecycle.run(cfg, tmp_path)  # the rerun resumes from step 100 and completes
    assert json.loads((tmp_path / "result.json").read_text())["status"] == "completed"


def test_non_finite_loss_stops_the_run_as_diverged(tiny, tmp_path, monkeypatch):
    original = train.Trainer.log_train

    def poison(self, logs):
        if self.progress.step >= 160:
            logs = {**logs, "critic_loss": torch.tensor(float("nan"))}
        original(self, logs)

    monkeypatch.setattr(train.Trainer, "log_train", poison)
    with pytest.raises(train.Diverged, match="critic_loss became nan at step 160"):
        lifecycle.run(lifecycle.to_config(tiny("budget.checkpoint_every=100")), tmp_path)
    record = json.loads((tmp_path / "result.json").read_text())
    assert record["status"] == "diverged" and "critic_loss" in record["error"]
    assert checkpoint.read(tmp_path / "checkpoint.pt")[0]["step"] == 100


def test_a_record_written_before_attempts_were_kept_reads_as_its_last_attempt():
    from rdr.storage import attempts
    from rdr.storage.run_record import Status, as_record

    old = {"status": "running", "started_at": "2026-12-01T00:00:00+00:00", "finished_at": None, "steps": 300,
           "wall_time_s": None, "env_steps_per_s": None, "hostname": "node7", "slurm": {"job_id": "5"},
           "torch_threads": 2, "identity": {}, "resumed_from": {"file": "checkpoint.pt", "step": 200, "rejected": []}}
    record = as_record({"status": "running", "started_at": "2026-12-02T00:00:00+00:00", "hostname": "node8",
                        "slurm": None, "torch_threads": 1})
    attempts.begin(record, as_record(old), start_step=200)
    assert record.restarts == 1
    assert record.attempts[0].to_json() == {
        "started_at": old["started_at"], "hostname": "node7", "slurm": {"job_id": "5"}, "torch_threads": 2,
        "finished_at": None, "status": "lost", "error": None, "start_step": 200, "steps": 300, "wall_time_s": None,
        "env_steps_per_s": None}
    record.end(Status.COMPLETED, 500, "2026-12-02T01:00:00+00:00")
    attempts.close(record, 100.0)
    assert record.attempts[1].env_steps_per_s == 3.0 and record.attempts[1].status == "completed"
    assert (record.wall_time_s, record.env_steps_per_s) == (100.0, 3.0)  # the old attempt has no wall time
