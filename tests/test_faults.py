"""Nothing silently wrong, under any fault: each probe on a real micro run, and a seeded
fault-injection soak (tests/faults.py) whose every outcome is the exact result or a clean refusal.

The reference runs are trained once for the module (one xdist worker runs it all). `RDR_SOAK=N` makes the soak
draw N faults instead of one of each kind: `RDR_SOAK=200 pytest tests/test_faults.py -k soak -s -n 0`.
"""

import contextlib
import errno
import io
import json
import math
import os
import pickle
import random
import shutil
import stat
import warnings
from pathlib import Path

import pytest
import torch
from faults import (
    KINDS,
    Runs,
    exact,
    full_disk_from,
    leftovers,
    micro,
    one_fault,
    read_only,
    readers_crash,
    reference_runs,
    rerun,
    snapshot,
    soak,
    table,
)
from helpers import ROOT
from hydra.core.hydra_config import HydraConfig

from analysis.cli import main as analysis_main
from analysis.runs import load_runs
from analysis.trajectories import load_run
from rdr.commands import plan
from rdr.setup.loading import load_agent
from rdr.setup.validation import ConfigError, validate
from rdr.storage import checkpoint
from rdr.storage.digests import NotAsWritten
from rdr.storage.records import RunDirectory, run_dirs_under
from rdr.storage.safeload import Unreadable, load_tensors

pytestmark = pytest.mark.xdist_group("faults")


@pytest.fixture(autouse=True)
def no_global_hydra_state_left():
    """These tests run the lifecycle in-process: none may leave a HydraConfig set for the next test of the worker."""
    before = HydraConfig.initialized()
    yield
    assert HydraConfig.initialized() == before


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    return reference_runs(tmp_path_factory.mktemp("faults"))


def copy_of(run: Path, tmp_path: Path) -> Path:
    shutil.copytree(run, tmp_path / "run")
    return tmp_path / "run"


def analysis(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = analysis_main(list(args))
    return code, out.getvalue(), err.getvalue()


def test_a_completed_run_with_a_cut_eval_csv_is_reported_damaged_never_counted(runs, tmp_path):
    """Probe 1: status, summary and curves leave it out and name the file; a rerun says so too."""
    run = copy_of(runs.whole, tmp_path)
    eval_csv = run / "eval.csv"
    eval_csv.write_bytes(eval_csv.read_bytes()[:200])
    code, out, err = analysis("status", str(run))
    assert code == 1 and f"{eval_csv} holds 0 rows, 200 bytes" in err and "the run's record vouches for 3 rows" in err
    assert "Restore eval.csv from a backup" in err
    assert analysis("summary", str(run))[0] == 1
    code, _, err = analysis("curves", str(run), "--out", str(tmp_path / "out"))
    assert code == 1 and not (tmp_path / "out").exists()
    result = rerun(run)
    assert result.refused is None and f"warning: {eval_csv} holds 0 rows" in result.stderr


def test_torn_rows_of_a_running_run_are_never_read_as_points(runs, tmp_path):
    run = copy_of(runs.killed, tmp_path)
    with open(run / "eval.csv", "ab") as f:
        f.write(b"400,-2292.69,0.0")  # the torn row
    runset = load_runs([run])
    (loaded,) = runset.runs
    assert list(loaded.evals["step"]) == [40, 80, 120] and "1 torn row(s) left out" in runset.warnings[0]


@pytest.mark.parametrize("loss", ["rows", "file"])
def test_a_log_that_lost_rows_is_restored_from_the_checkpoint(runs, tmp_path, loss):
    """Probe 2: the resumed run is exact, and says what it restored."""
    run = copy_of(runs.killed, tmp_path)
    eval_csv = run / "eval.csv"
    if loss == "rows":
        eval_csv.write_bytes(b"".join(eval_csv.read_bytes().splitlines(keepends=True)[:2]))
    else:
        eval_csv.unlink()
    result = rerun(run)
    assert exact(run, runs.whole) is None
    held = "held 1 whole rows up to step 80" if loss == "rows" else "was missing"
    assert f"{eval_csv} {held}; checkpoint.pt vouches for 2: restored from checkpoint.pt" in result.stderr
    assert json.loads((run / "result.json").read_text())["resumed_from"]["repaired"]


def test_a_completed_record_without_final_return_is_refused_unchanged(runs, tmp_path):
    """Probe 3 (any required key): a message naming result.json and the key, nothing left behind."""
    run = copy_of(runs.whole, tmp_path)
    record = json.loads((run / "result.json").read_text())
    del record["final_return"]
    (run / "result.json").write_text(json.dumps(record))
    before = snapshot(run)
    result = rerun(run)
    assert f"{run / 'result.json'} lacks final_return, which every completed record holds" in result.refused
    assert snapshot(run) == before and not (run / ".hydra_pending").exists()


def test_a_full_disk_at_a_checkpoint_is_one_message_and_leaves_nothing_behind(runs, tmp_path, monkeypatch):
    """Probe 4, by ENOSPC from fsync once the step-80 checkpoint's chunk is written (on a real tmpfs:
    docs/reliability.md): result.json says failed, no temporary file or orphan chunk stays, and the rerun in place
    once space is back is exact."""
    run = copy_of(runs.killed, tmp_path)
    (run / "checkpoint.prev.pt").replace(run / "checkpoint.pt")  # resumes from step 40, checkpoints at 80
    real_write = checkpoint.write

    def on_a_filling_disk(*args, **kwargs):
        with full_disk_from(2):
            return real_write(*args, **kwargs)

    monkeypatch.setattr(checkpoint, "write", on_a_filling_disk)
    result = rerun(run)
    monkeypatch.undo()
    assert "No space left on device" in result.refused and "Free space" in result.refused
    assert len(result.refused.splitlines()) <= 3 and "Traceback" not in result.refused
    assert json.loads((run / "result.json").read_text())["status"] == "failed"
    assert leftovers(run) == []
    assert rerun(run).refused is None and exact(run, runs.whole) is None


def test_symlinked_run_directories_are_followed_by_training_the_sweeper_and_analysis(runs, tmp_path):
    """Probe 5: one decision, follow them, everywhere; a run reached by two paths counts once."""
    elsewhere = copy_of(runs.whole, tmp_path / "storage")
    root = tmp_path / "root"
    (root / "td3").mkdir(parents=True)
    (root / "td3" / "seed0").symlink_to(elsewhere)
    (root / "again").symlink_to(root / "td3")
    assert run_dirs_under([root]) == [root / "again" / "seed0"]  # the first path in sorted order
    assert rerun(root / "td3" / "seed0").stderr == ""  # training: completed, skipped
    (run,) = load_runs([root]).runs
    assert run.final_return == json.loads((elsewhere / "result.json").read_text())["final_return"]
    rates = plan.measured_rates(root)
    assert sum("1 completed run" in rate.source for rate in rates.values()) == 1


def test_agent_pt_is_verified_and_never_advises_weights_only_false(runs, tmp_path, capsys):
    """Probe 6: a cut agent.pt is named with its vouched digest; a code-executing one is never run, and the message
    says what is wrong instead of torch's advice; a record without digests loads with a warning."""
    run = copy_of(runs.whole, tmp_path)
    agent = run / "agent.pt"
    data = agent.read_bytes()
    agent.write_bytes(data[: len(data) // 2])
    with pytest.raises(NotAsWritten, match=f"{agent} holds .* the run's record vouches for"):
        load_agent(run)

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    torch.save({"x": Payload()}, agent)
    with pytest.raises(Unreadable) as err:
        load_tensors(agent, agent)
    assert "a reference to" in str(err.value) and "weights_only" not in str(err.value)
    assert not (tmp_path / "pwned").exists()
    agent.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(Unreadable) as err:
        load_tensors(agent, agent)
    assert "weights_only" not in str(err.value) and not (tmp_path / "pwned").exists()
    legacy = next((ROOT / "tests/data/legacy_runs").rglob("agent.pt")).parent
    load_agent(legacy)
    assert f"warning: {legacy / 'agent.pt'} is loaded unverified" in capsys.readouterr().err


def test_a_replay_chunk_replaced_with_its_hash_rewritten_falls_back_to_the_previous_checkpoint(runs, tmp_path):
    """Probe 7: the chunk verifies by hash but does not decode; the restore is part of verification, so the run
    resumes from checkpoint.prev.pt and finishes exact."""
    run = copy_of(runs.killed, tmp_path)
    header, payload = checkpoint.read(run / "checkpoint.pt")
    entry = header["replay"]["chunks"]["0"]
    forged = b"not a torch file, but hashed like one"
    (run / "replay" / entry["file"]).write_bytes(forged)
    entry.update(sha256=__import__("hashlib").sha256(forged).hexdigest(), bytes=len(forged))
    (run / "checkpoint.pt").write_bytes(checkpoint.encode(header, load_tensors(payload, "state")))
    result = rerun(run)
    assert "cannot be restored" in result.stderr and exact(run, runs.whole) is None
    assert json.loads((run / "result.json").read_text())["resumed_from"]["file"] == "checkpoint.prev.pt"


@pytest.mark.parametrize("override, message", [
    ("+env.kwargs.goal=[1e9,1e9]", "goal=[1000000000.0, 1000000000.0] is not allowed; it must lie in [-2, 2]^2"),
    ("+env.kwargs.start=[0,2.5]", "start=[0, 2.5] is not allowed; it must lie in [-2, 2]^2"),
])
def test_task_kwargs_outside_the_tasks_box_are_refused_before_anything_exists(tmp_path, override, message):
    """Probe 8."""
    from omegaconf import OmegaConf

    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]").replace("^", r"\^")):
        validate(OmegaConf.to_object(micro(override, f"run_root={tmp_path}")))
    assert list(tmp_path.iterdir()) == []


def test_a_restore_that_fails_after_verification_is_a_refusal(runs, tmp_path, monkeypatch):
    """Point 10: a code change that alters shapes under the same identity is refused naming both checkpoints."""
    import rdr.run.lifecycle as lifecycle

    run = copy_of(runs.killed, tmp_path)
    real = lifecycle._build

    def wider(directory, cfg, *args):
        cfg.algo.hidden = [9]
        return real(directory, cfg, *args)

    monkeypatch.setattr(lifecycle, "_build", wider)
    before = snapshot(run)
    result = rerun(run)
    assert result.refused.count("verified, but cannot be restored") == 2 and "size mismatch" in result.refused
    assert "result.json's git_commit" in result.refused and snapshot(run) == before


def test_the_dry_run_shows_the_fallback_to_the_previous_checkpoint(runs, tmp_path):
    """Point 10."""
    run = copy_of(runs.killed, tmp_path)
    identity = json.loads((run / "result.json").read_text())["identity"]
    assert plan.job_state(RunDirectory(run), identity, "never")[:2] == (plan.RESUME, 80)
    with open(run / "checkpoint.pt", "r+b") as f:
        f.seek(500)
        f.write(b"\0" * 8)
    state, step, detail = plan.job_state(RunDirectory(run), identity, "never")
    assert (state, step) == (plan.RESUME, 40) and detail.startswith(f"{run / 'checkpoint.pt'}: content hash")
    assert detail.endswith("falls back to checkpoint.prev.pt")
    (run / "checkpoint.prev.pt").unlink()
    assert plan.job_state(RunDirectory(run), identity, "never")[0] == plan.REJECTED


def test_soak(runs, tmp_path):
    """Each fault of the catalogue at a random place (CI: one of each kind, seed 0); every outcome exact or refused,
    and the refusal's remedy then exact."""
    count = int(os.environ.get("RDR_SOAK", "0"))
    if count:
        outcomes = soak(int(os.environ.get("RDR_SOAK_SEED", "1")), count, tmp_path, runs)
    else:
        rng = random.Random(0)
        outcomes = []
        for kind in KINDS:
            (tmp_path / kind).mkdir()
            outcomes.append(one_fault(kind, rng, tmp_path / kind, runs))
    print("\n" + table(outcomes))
    failures = [f"{o.kind}: {o.what}: {o.detail}" for o in outcomes if o.verdict == "failure"]
    assert failures == []


def test_jobs_that_differ_only_in_a_runtime_key_are_named_before_launch(tmp_path):
    """Point 10: the sweeper refuses them (hydra_plugins/rdr_sweeper: check_and_plan) with this list."""
    from hydra import compose, initialize_config_dir

    jobs = [[f"run_root={tmp_path}", "sweep=s", f"threads={n}", "algo=td3", "beta=0"] for n in (1, 2)]
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        configs = [compose("config", overrides=job, return_hydra_config=True) for job in jobs]
        seed1 = compose("config", overrides=[*jobs[0], "seed=1"], return_hydra_config=True)
    (line,) = plan.shared_directories(jobs, [plan.job_dir(c) for c in configs])
    assert line.splitlines()[1:] == [f"    {' '.join(job)}" for job in jobs]
    assert plan.shared_directories([jobs[0], [*jobs[0], "seed=1"]], [plan.job_dir(configs[0]), plan.job_dir(seed1)]) \
        == []
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_at_any_write_or_fsync_of_a_run_is_one_message(runs, tmp_path):
    """Every write path: ENOSPC from each write and fsync of a resume in turn (the run's record, the lock, the logs,
    the checkpoint, agent.pt, the trajectories): the storage message naming the run, nothing of the failed write
    left, and the rerun in place exact; or, where the failed write is one the run does without, exact at once."""
    with full_disk_from(math.inf) as calls:
        assert rerun(copy_of(runs.killed, tmp_path / "count")).refused is None
    assert calls[0] > 10
    for at in range(1, calls[0] + 1):
        run = copy_of(runs.killed, tmp_path / str(at))
        with full_disk_from(at):
            first = rerun(run)
        assert first.crashed is None, (at, first.crashed)
        assert leftovers(run) == [], at
        if first.refused is not None:
            assert "No space left on device" in first.refused and "Free space" in first.refused, (at, first.refused)
            assert str(run) in first.refused and len(first.refused.splitlines()) <= 3
            assert rerun(run).refused is None
        assert exact(run, runs.whole) is None, at


@pytest.mark.parametrize("name", ["result.json", "eval.csv", "train.csv"])
@pytest.mark.parametrize("which", ["whole", "killed"])
def test_a_byte_that_is_not_utf8_is_a_refusal_naming_the_file_for_every_reader(runs, tmp_path, name, which):
    """A flipped bit that leaves a text file undecodable: the rerun, the dry run, the analysis and the loaders of
    agent.pt and the trajectories refuse it naming the file (or repair it from the checkpoint); none raises
    UnicodeDecodeError."""
    run = copy_of(getattr(runs, which), tmp_path)
    target = run / name
    data = bytearray(target.read_bytes())
    data[len(data) // 2] = 0xFF
    target.write_bytes(bytes(data))
    assert readers_crash(run, runs) is None
    result = rerun(run)
    assert result.crashed is None
    assert str(target) in (result.refused or result.stderr) or exact(run, runs.whole) is None
    if name == "result.json":
        for load in (load_agent, load_run):
            with pytest.raises(ValueError, match=f"{target} cannot be read as a run record"):
                load(run)


def test_a_read_only_run_directory_is_the_storage_message_and_changes_nothing(runs, tmp_path):
    run = copy_of(runs.killed, tmp_path)
    before = snapshot(run)
    with read_only(run):
        result = rerun(run)
    assert f"Read-only file system: '{run / '.lock'}'" in result.refused and "make" in result.refused
    assert f"{run / 'result.json'} was not changed by this launch" in result.refused and snapshot(run) == before
    assert rerun(run).refused is None and exact(run, runs.whole) is None


def test_a_result_pickle_others_can_write_is_never_loaded_and_a_damaged_one_is_refused(tmp_path):
    """The SLURM launcher unpickles a job's result only from a file and folders no one else can write, and refuses a
    cut or replaced one, each naming the file (hydra_plugins/rdr_slurm/results.py)."""
    from hydra.core.utils import JobReturn, JobStatus
    from submitit.core.utils import cloudpickle_dump
    from submitit.slurm.slurm import SlurmJob

    from hydra_plugins.rdr_slurm.results import ResultRefused, job_result

    folder = tmp_path / "sweep" / ".submitit" / "7"
    folder.mkdir(parents=True, mode=0o755)
    job = SlurmJob(folder, "7_0")
    pickle_path = job.paths.result_pickle
    cloudpickle_dump(("success", JobReturn(overrides=["seed=0"], status=JobStatus.COMPLETED)), pickle_path)
    pickle_path.chmod(0o644)
    assert job_result(job, ["seed=0"]).status == JobStatus.COMPLETED
    for place in (pickle_path, folder, folder.parent, tmp_path / "sweep"):
        place.chmod(place.stat().st_mode | stat.S_IWGRP)
        with pytest.raises(ResultRefused, match=f"{pickle_path} was not loaded: {place} can be written by its group"):
            job_result(job, ["seed=0"])
        place.chmod(place.stat().st_mode & ~stat.S_IWGRP)
    if os.getuid() == 0:  # only root can give a file away
        os.chown(folder, 4321, -1)
        with pytest.raises(ResultRefused, match=f"{folder} belongs to user id 4321"):
            job_result(job, ["seed=0"])
        os.chown(folder, 0, -1)
    with pytest.raises(ResultRefused, match=f"{pickle_path} holds the result of another job"):
        job_result(job, ["seed=1"])
    pickle_path.write_bytes(pickle_path.read_bytes()[:40])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # submitit's "EOFError on file ..., trying again"
        with pytest.raises(ResultRefused, match=f"{pickle_path} cannot be read as the job's result"):
            job_result(job, ["seed=0"])


def test_a_changed_digest_in_a_completed_record_blames_the_record_not_the_file(runs, tmp_path):
    """A bit flip in result.json's digest of train.csv once made the rerun warn that train.csv was changed, and
    restoring train.csv could not help; the record's digest of its digests names result.json instead."""
    run = copy_of(runs.whole, tmp_path)
    record = json.loads((run / "result.json").read_text())
    digest = record["files"]["train.csv"]["sha256"]
    record["files"]["train.csv"]["sha256"] = ("1" if digest[0] == "0" else "0") + digest[1:]
    (run / "result.json").write_text(json.dumps(record, indent=2))
    before = snapshot(run)
    result = rerun(run)
    assert f"{run / 'result.json'} holds digests of its files that were changed after the run wrote them" in \
        result.refused and "Restore it from a backup, or move it away" in result.refused
    assert snapshot(run) == before and "train.csv" not in result.refused
    (skipped,) = load_runs([run]).skipped
    assert "holds digests of its files that were changed" in skipped


def test_a_tracker_that_cannot_open_its_files_on_a_full_disk_is_the_storage_message(runs, tmp_path, monkeypatch):
    """Found by the soak: ENOSPC while TensorBoard opened its event file failed the run with the tracker's own
    error; a tracker that could not start because of the storage is the storage message."""
    from rdr.recording import tracking

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "events.out.tfevents")

    monkeypatch.setattr(tracking.TensorBoard, "__init__", full)
    run = copy_of(runs.killed, tmp_path)
    result = rerun(run, "logger=tensorboard")
    monkeypatch.undo()
    assert result.crashed is None
    assert "logger=tensorboard: could not start" in result.refused and "No space left on device" in result.refused
    assert f"{run / 'result.json'} records the run as failed" in result.refused and "Free space" in result.refused
    assert rerun(run).refused is None and exact(run, runs.whole) is None
