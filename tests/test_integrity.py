"""Checkpoint integrity: real files damaged the way a disk, a partial write or a user damages them.

One tiny run is trained once and keeps its two checkpoints (step 200, and step 100 as checkpoint.prev.pt);
every test copies it as a killed run would leave it (result.json: running) and damages the copy. Where a
good checkpoint is left, the resumed run must finish with exactly the undamaged run's result; where none
is, the launch is refused with a message naming the file and nothing in the directory changes.
"""

import fcntl
import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import ROOT, TINY, compose_config
from hydra.errors import CompactHydraException

import rdr.run.lifecycle as lifecycle
from analysis.cli import main as analysis_main
from rdr.config.identity import RunDirectoryConflict, identity_of
from rdr.setup.validation import ConfigError
from rdr.storage import checkpoint
from rdr.storage.buffer import ReplayBuffer
from rdr.storage.checkpoint import CheckpointRejected
from rdr.storage.records import CsvLog, RunDirectory, RunRecordUnreadable

TIMING = ["wall_time_s", "env_steps_per_s"]
FINITE_FLOATS = np.full(1000, 0.5, np.float32).tobytes()  # 4000 bytes that decode as plausible weights


def cfg(*overrides: str):
    return compose_config(*TINY, *overrides)


def identity(*overrides: str) -> dict:
    config = lifecycle.to_config(cfg(*overrides))
    return identity_of(config, config.n_actors or config.algo.default_actors)


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> Path:
    """The undamaged run, completed, with both checkpoints kept."""
    path = tmp_path_factory.mktemp("integrity") / "whole"
    lifecycle.run(cfg("keep_checkpoint=true"), path)
    return path


@pytest.fixture
def killed(whole, tmp_path) -> Path:
    """A copy of the run as a SIGKILL after its step-200 checkpoint leaves it."""
    path = tmp_path / "run"
    shutil.copytree(whole, path)
    (path / "agent.pt").unlink()
    set_record(path, status="running", final_return=None)
    return path


def set_record(path: Path, **values) -> None:
    record = json.loads((path / "result.json").read_text())
    (path / "result.json").write_text(json.dumps({**record, **values}))


def overwrite(path: Path, data: bytes, at: float = 0.5) -> None:
    with open(path, "r+b") as f:
        f.seek(int(path.stat().st_size * at))
        f.write(data)


def newest_chunk(run: Path) -> Path:
    header, _ = checkpoint.read(run / "checkpoint.pt")
    return run / "replay" / header["replay"]["chunks"]["0"]["file"]


def short_chunk(run: Path) -> None:
    """The newest chunk replaced by a well-formed one that holds 120 of its 200 rows."""
    path = newest_chunk(run)
    part = torch.load(path, weights_only=True)
    torch.save({k: v[:120].clone() for k, v in part.items()}, path)


def non_finite_state(path: Path) -> None:
    """A checkpoint whose hash is right but whose actor weights hold NaN (a corrupt process wrote it)."""
    header, payload = checkpoint.read(path)
    state = torch.load(io.BytesIO(payload), weights_only=True)
    weights = next(iter(state["agent"]["actors"]))
    state["agent"]["actors"][weights][..., 0] = float("nan")
    path.write_bytes(checkpoint.encode(header, state))


def digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def assert_same_result(a: Path, b: Path) -> None:
    pd.testing.assert_frame_equal(pd.read_csv(a / "eval.csv").drop(columns=TIMING),
                                  pd.read_csv(b / "eval.csv").drop(columns=TIMING))
    pd.testing.assert_frame_equal(pd.read_csv(a / "train.csv"), pd.read_csv(b / "train.csv"))
    ra, rb = (json.loads((p / "result.json").read_text()) for p in (a, b))
    assert rb["status"] == "completed" and ra["final_return"] == rb["final_return"]


DAMAGE = {
    "4000 bytes of finite floats": (lambda run: overwrite(run / "checkpoint.pt", FINITE_FLOATS),
                                    "content hash mismatch"),
    "0xFF bytes": (lambda run: overwrite(run / "checkpoint.pt", b"\xff" * 4000), "content hash mismatch"),
    "truncated": (lambda run: os.truncate(run / "checkpoint.pt", 3000), "cut short"),
    "non-finite weights, right hash": (lambda run: non_finite_state(run / "checkpoint.pt"), "holds NaN or inf"),
    "replay chunk deleted": (lambda run: newest_chunk(run).unlink(), "which is missing"),
    "short replay chunk": (short_chunk, "expected .* bytes .*200 rows.*, found"),
    "replay chunk overwritten": (lambda run: overwrite(newest_chunk(run), FINITE_FLOATS), "content hash mismatch"),
}


@pytest.mark.parametrize("damage", DAMAGE)
def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_one(killed, damage):
    damage_fn, reason = DAMAGE[damage]
    damage_fn(killed)
    found = checkpoint.find(RunDirectory(killed), identity())
    assert found.path.name == "checkpoint.prev.pt" and found.step == 100
    (line,) = found.rejected
    assert line.startswith(str(killed / "checkpoint.pt"))
    assert re.search(reason, line), line


def test_the_fallback_run_finishes_with_the_undamaged_result_and_drops_torn_rows(whole, killed, capsys):
    overwrite(newest_chunk(killed), FINITE_FLOATS)  # the file itself still looks whole: same size
    with open(killed / "eval.csv", "a") as f:
        f.write("6")  # a row cut short by a crash mid-append
    with open(killed / "train.csv", "a") as f:
        f.write("250,1.0\r\n")  # a whole line with a wrong field count
    lifecycle.run(cfg("keep_checkpoint=true"), killed)
    err = capsys.readouterr()
    assert "content hash mismatch" in err.err and "from step 100 (the previous good checkpoint" in err.out
    assert_same_result(whole, killed)
    record = json.loads((killed / "result.json").read_text())
    assert record["resumed_from"]["file"] == "checkpoint.prev.pt" and record["resumed_from"]["step"] == 100
    assert "checkpoint.pt: names the replay chunk" in record["resumed_from"]["rejected"][0]
    # the rejected file was set aside, not rotated in: the kept pair is the new step 200 and the good step 100
    assert (killed / "checkpoint.rejected.pt").exists()
    assert checkpoint.find(RunDirectory(killed), identity()).step == 200
    assert checkpoint.verify(killed / "checkpoint.prev.pt", killed / "replay", identity()).step == 100


def test_no_good_checkpoint_is_refused_unchanged_and_retry_restart_starts_again(whole, killed):
    non_finite_state(killed / "checkpoint.pt")
    os.truncate(killed / "checkpoint.prev.pt", 3000)
    before = digest(killed)
    with pytest.raises(CheckpointRejected) as refused:
        lifecycle.run(cfg(), killed)
    message = str(refused.value)
    assert isinstance(refused.value, CompactHydraException)  # Hydra prints it as a message, no traceback
    assert f"{killed / 'checkpoint.pt'}: agent.actors." in message and "holds NaN or inf" in message
    assert f"{killed / 'checkpoint.prev.pt'}: content hash mismatch" in message and "retry=restart" in message
    assert digest(killed) == before  # not recorded as diverged, nothing trimmed
    lifecycle.run(cfg("retry=restart"), killed)
    assert_same_result(whole, killed)


@pytest.mark.parametrize(("foreign", "difference"), [
    (["seed=1"], "seed: stored 0, requested 1"), (["algo=td3", "beta=0"], "algo.name: stored 'darc', requested 'td3'")])
def test_a_checkpoint_of_another_run_is_refused_with_the_differing_keys(killed, foreign, difference):
    """The killed directory becomes a run of `foreign` that died before its first checkpoint, with the
    seed-0 DARC run's checkpoint files copied into it (its record made consistent with the foreign identity)."""
    ident = identity(*foreign)
    set_record(killed, identity=ident, config=None, algo=ident["algo"]["name"], seed=ident["seed"],
               beta=ident["beta"], n_actors=ident["n_actors"])
    (killed / ".hydra_pending").mkdir()
    before = digest(killed)
    with pytest.raises(RunDirectoryConflict, match=f"(?s)checkpoint.pt is a checkpoint of another configuration.*"
                                                   f"{difference}"):
        lifecycle.run(cfg(*foreign), killed)
    assert not (killed / ".hydra_pending").exists()
    assert digest(killed) == before


def test_an_unreadable_result_json_is_a_message_naming_it(killed):
    (killed / "result.json").write_text('{"status": "runn')
    before = digest(killed)
    with pytest.raises(RunRecordUnreadable, match=f"{killed / 'result.json'} cannot be read as a run record") as e:
        lifecycle.run(cfg(), killed)
    assert isinstance(e.value, CompactHydraException)
    assert digest(killed) == before


def test_a_diverged_run_is_skipped_unless_retried(whole, killed, capsys):
    set_record(killed, status="diverged", error="Diverged: critic_loss became nan at step 250")
    before = digest(killed)
    assert np.isnan(lifecycle.run(cfg(), killed))
    out = capsys.readouterr().out
    assert "diverged (Diverged: critic_loss became nan at step 250); rerun with retry=diverged" in out
    assert digest(killed) == before
    lifecycle.run(cfg("retry=diverged"), killed)  # resumes from the last good checkpoint, step 200
    assert "resuming" in capsys.readouterr().out
    assert_same_result(whole, killed)


def test_status_reports_checkpoints_that_fail_verification(killed, capsys):
    overwrite(killed / "checkpoint.pt", b"\xff" * 4000)
    assert analysis_main(["status", str(killed), "--stale-minutes", "0"]) == 0
    out = capsys.readouterr().out
    assert f"checkpoint failed verification: {killed / 'checkpoint.pt'}: content hash mismatch" in out
    assert "checkpoint.prev.pt" not in out


def test_resume_trim_keeps_only_whole_ordered_rows(tmp_path):
    path = tmp_path / "eval.csv"
    path.write_bytes(b"step,return_mean\r\n100,1.5\r\n200,2.5\r\n150,9\r\n300\r\n400,4.5\r\n500,5.5\r\n6")
    log = CsvLog(path)
    log.trim_after(400)
    assert path.read_bytes() == b"step,return_mean\r\n100,1.5\r\n200,2.5\r\n400,4.5\r\n"
    log.write({"step": 500, "return_mean": 5.0})
    assert pd.read_csv(path)["step"].tolist() == [100, 200, 400, 500]
    path.write_bytes(b"step,ret")  # a header torn before its first row: nothing was logged
    CsvLog(path).trim_after(400)
    assert not path.exists()


def test_a_checkpoint_is_durable_before_it_is_committed(tmp_path, monkeypatch):
    """Every chunk and the new checkpoint are fsynced, and their directories, before checkpoint.pt names them."""
    events = []
    fsync, replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                 fsync(fd)))
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append(("rename", str(b))), replace(a, b)))
    checkpoint.write(RunDirectory(tmp_path), small_buffer_with(4), {"agent": {}}, {"seed": 0}, step=4)
    chunk = str(tmp_path / "replay" / "chunk00000.v1.pt")
    tmp = str(tmp_path / ".checkpoint.pt.tmp")
    assert events == [("fsync", str(tmp_path / "replay" / ".chunk00000.v1.pt.tmp")), ("rename", chunk),
                      ("fsync", str(tmp_path / "replay")), ("fsync", tmp),
                      ("rename", str(tmp_path / "checkpoint.pt")), ("fsync", str(tmp_path))]


def small_buffer_with(rows: int, buffer: ReplayBuffer | None = None) -> ReplayBuffer:
    buffer = buffer or ReplayBuffer(3, 2, 10, torch.device("cpu"))
    for _ in range(rows):
        buffer.add(np.ones(3), np.ones(2), 1.0, np.ones(3), False)
    return buffer


@pytest.mark.parametrize("dies_at", ["chunk rename", "rotation", "commit"])
def test_a_crash_at_any_point_of_a_save_leaves_the_last_committed_checkpoint(tmp_path, monkeypatch, dies_at):
    run, ident = RunDirectory(tmp_path), {"seed": 0}
    buffer = small_buffer_with(2)
    checkpoint.write(run, buffer, {"agent": {}}, ident, step=2)
    checkpoint.write(run, small_buffer_with(2, buffer), {"agent": {}}, ident, step=4)
    calls, replace = [], os.replace

    def dying_replace(a, b):
        calls.append(b)
        if len(calls) == ["chunk rename", "rotation", "commit"].index(dies_at) + 1:
            raise KeyboardInterrupt  # the process dies here
        replace(a, b)

    monkeypatch.setattr(os, "replace", dying_replace)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.write(run, small_buffer_with(2, buffer), {"agent": {}}, ident, step=6)
    monkeypatch.setattr(os, "replace", replace)
    found = checkpoint.find(run, ident)
    assert found.step == 4 and found.rejected == []
    assert found.path.name == ("checkpoint.prev.pt" if dies_at == "commit" else "checkpoint.pt")


@pytest.mark.parametrize(("override", "message"), [
    ("sweep=../../escape", "sweep='../../escape': must be one directory name inside run_root"),
    ("sweep=/tmp/abs", "sweep='/tmp/abs'"), ("sweep=a/b", "sweep='a/b'"), ("env.name=..", "env.name='..'"),
    ("retry=always", "retry='always': use null, diverged"),
])
def test_path_forming_values_and_retry_are_checked_before_anything_is_created(tmp_path, override, message):
    with pytest.raises(ConfigError, match=message):
        lifecycle.run(cfg(override, f"run_root={tmp_path}"))
    assert not list(tmp_path.iterdir())


def test_refused_launches_leave_nothing_behind(tmp_path):
    def launch(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(ROOT / "launch.py"), "progress=false", *args], cwd=tmp_path,
                              capture_output=True, text=True, timeout=300)

    escape = launch("sweep=../escape", "run_root=runs")
    assert escape.returncode == 1 and "sweep='../escape': must be one directory name" in escape.stderr
    assert "Traceback" not in escape.stderr and not list(tmp_path.iterdir())  # no runs/, no escape/
    run = tmp_path / "runs" / "default" / "demo" / "darc" / "nav2d_v1" / "beta0.001-n2" / "seed0"
    run.mkdir(parents=True)
    with open(run / ".lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        busy = launch("run_root=runs")
    assert busy.returncode == 1 and "is being run by another process right now" in busy.stderr
    assert not (run / ".hydra_pending").exists() and not (run / "result.json").exists()
