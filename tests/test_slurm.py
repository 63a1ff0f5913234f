"""launcher=slurm against a real one-node SLURM cluster (scripts/slurm_cluster.sh start; .ci/run starts it).

Five sweeps run side by side on the cluster, each under a timeout, and SLURM does to their jobs what a shared
cluster does: one array job runs to the end (the reference), and a rerun of it submits nothing; `scontrol
requeue`, a preemption by a job of a higher-priority partition and a time limit each interrupt a job, which
resumes exactly; `scancel`, SIGKILL and a time limit with no requeue left each end a job without a result,
and their sweeps end with the closing count and a message naming the run, and a rerun resumes them. Every
resumed run must equal the reference bit for bit (eval.csv and train.csv, timing columns aside).

Without a cluster these tests skip and say how to start one; under CI=true they fail instead.
"""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest
from slurm_cluster import skip_without_cluster

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slurm, pytest.mark.xdist_group("slurm"), pytest.mark.usefixtures("slurm_cluster")]
skip_without_cluster()

# TD3 on 2DNav-v1 with tiny networks and 50-step episodes: 1000 steps in seconds, checkpoints every 250 steps.
RUN = ["algo=td3", "beta=0", "env=nav2d_v1", "env.max_episode_steps=50", "algo.hidden=[8]", "algo.batch_size=8",
       "budget=smoke", "budget.total_steps=1000", "budget.start_steps=100", "budget.eval_every=250",
       "budget.final_window=500", "budget.checkpoint_every=250", "trajectory_starts=0", "progress=false",
       "device=cpu"]
# One CPU per job (threads follows it), a small memory request, and a watchdog that decides in seconds.
LAUNCHER = ["launcher=slurm", "hydra.launcher.partition=debug", "hydra.launcher.cpus_per_task=1",
            "hydra.launcher.mem_gb=1", "hydra.launcher.timeout_min=10", "hydra.launcher.poll_s=1",
            "hydra.launcher.result_wait_s=3"]
# A one-minute limit: SLURM checks limits every 30 s, so with signal_delay_s=1 the warning (USR2) comes 30-60 s
# after the start and the kill 30 s after the warning (measured on SLURM 22.05).
ONE_MINUTE = ["hydra.launcher.timeout_min=1", "hydra.launcher.signal_delay_s=1"]
SWEEP_TIMEOUT_S = 420
TIMING = ["wall_time_s", "env_steps_per_s"]


class Sweep:
    """One `python launch.py -m` of RUN into run_root/<name>, in the background."""

    def __init__(self, root: Path, name: str, seeds: str, *extra: str) -> None:
        self.root, self.name, self.args = root, name, ["-m", *RUN, *LAUNCHER, f"seed={seeds}", f"sweep={name}",
                                                       f"run_root={root}", *extra]
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self, *extra: str) -> None:
        self.proc = subprocess.Popen([sys.executable, str(ROOT / "launch.py"), *self.args, *extra], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "OMP_NUM_THREADS": "1"})

    def finish(self) -> tuple[int, str, str]:
        try:
            out, err = self.proc.communicate(timeout=SWEEP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            subprocess.run(["scancel", "--name=launch"], capture_output=True)
            pytest.fail(f"sweep {self.name} still running after {SWEEP_TIMEOUT_S} s:\n{out[-3000:]}\n{err[-3000:]}")
        return self.proc.returncode, out, err

    def run_dir(self, seed: int) -> Path:
        (found,) = (self.root / self.name).glob(f"smoke/td3/*/*/*/seed{seed}")
        return found

    def record(self, seed: int) -> dict:
        return json.loads((self.run_dir(seed) / "result.json").read_text())

    def submitted(self) -> list[str]:
        """The job folders submitit made (one per job, ARRAY_TASK for array tasks)."""
        folder = self.root / self.name / ".submitit"
        return sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []


def slurm_id(record: dict) -> str:
    """The job's id as scancel takes it: ARRAY_TASK for an array task (22.05's scancel refuses a task's own id)."""
    ids = record["slurm"]
    return f"{ids['array_job_id']}_{ids['array_task_id']}" if "array_job_id" in ids else ids["job_id"]


def job_pid(job_id: str) -> int:
    """The job's Python process (submitit's runner, not the srun that started it), found by its SLURM_JOB_ID."""
    for proc in Path("/proc").iterdir():
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
            if (argv[0] == sys.executable.encode() and b"submitit.core._submit" in argv
                    and f"\0SLURM_JOB_ID={job_id}\0".encode() in b"\0" + (proc / "environ").read_bytes()):
                return int(proc.name)
        except (OSError, ValueError):
            continue
    raise AssertionError(f"no process of SLURM job {job_id}")


def process_state(pid: int) -> tuple[str, bool] | None:
    """(the state letter, whether a signal is pending) of a process; None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    pending = re.findall(r"^(?:SigPnd|ShdPnd):\s*([0-9a-f]+)$", status, re.M)
    return re.search(r"^State:\s*(\S)", status, re.M).group(1), any(int(mask, 16) for mask in pending)


def stop_at_checkpoint(sweep: Sweep, seed: int, timeout: float = 300) -> int:
    """The seed's run, found as soon as its job runs and stopped (SIGSTOP) the moment its first checkpoint
    exists; its pid. A fault sent to the stopped run lands mid-run however fast the machine trains: found by a
    slower poll, a 1000-step run could end before the fault came and the fault would find nothing to interrupt."""
    deadline = time.monotonic() + timeout
    pid = None
    while time.monotonic() < deadline:
        found = list((sweep.root / sweep.name).glob(f"smoke/td3/*/*/*/seed{seed}/result.json"))
        if found and pid is None and (slurm := json.loads(found[0].read_text()).get("slurm")):
            pid = job_pid(slurm["job_id"])
        if pid is not None and (found[0].parent / "checkpoint.pt").exists():
            os.kill(pid, signal.SIGSTOP)
            while (state := process_state(pid)) is not None and state[0] != "T" and time.monotonic() < deadline:
                time.sleep(0.01)  # the stop takes effect
            return pid
        assert sweep.proc.poll() is None, sweep.proc.communicate()
        time.sleep(0.005)
    raise AssertionError(f"no checkpoint of seed {seed} in sweep {sweep.name} after {timeout} s")


def continue_when_signalled(pid: int, timeout: float = 120) -> None:
    """Continue the stopped run once a signal is pending for it (SLURM's SIGTERM or USR2; slurmstepd may send
    SIGCONT itself, or SIGKILL), so that the run handles the fault at its next step."""
    deadline = time.monotonic() + timeout
    while process_state(pid) == ("T", False) and time.monotonic() < deadline:
        time.sleep(0.05)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGCONT)


def fault_mid_run(sweep: Sweep, seed: int, fault: Callable[[dict], object]) -> None:
    """Stop the seed's run at its first checkpoint, call `fault` with its record, and continue the run once the
    fault's signal is pending."""
    pid = stop_at_checkpoint(sweep, seed)
    try:
        fault(sweep.record(seed))
    finally:
        continue_when_signalled(pid)


def node_cpus() -> tuple[int, int]:
    node = subprocess.run(["scontrol", "show", "node", "localhost"], capture_output=True, text=True).stdout
    return int(re.search(r"CPUTot=(\d+)", node).group(1)), int(re.search(r"CPUAlloc=(\d+)", node).group(1))


def preempt(job: str) -> None:
    """A job of partition urgent asks for the free CPUs and one more: SLURM preempts `job` (partition
    preemptible, PreemptMode=REQUEUE; the other partitions' jobs are never preempted). Tried again if jobs
    ending meanwhile made room without preempting."""
    for _ in range(10):
        total, allocated = node_cpus()
        urgent = subprocess.run(["sbatch", "--parsable", "-p", "urgent", f"--cpus-per-task={total - allocated + 1}",
                                 "-o", "/dev/null", "--wrap", "sleep 2"], capture_output=True, text=True, check=True)
        for _ in range(50):
            state = subprocess.run(["squeue", "-h", "-j", job, "-o", "%T"], capture_output=True, text=True).stdout
            if state.strip() != "RUNNING":
                return
            time.sleep(0.1)
        subprocess.run(["scancel", urgent.stdout.strip()], capture_output=True)
    raise AssertionError(f"job {job} was never preempted")


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """All five sweeps with their faults, then the reruns of three; returns (sweeps, {name: (returncode, stdout,
    stderr)}, {name: the rerun's (returncode, stdout, stderr)}). The sweeps' names keep their runs apart; seeds
    0-2 of `whole` are the references of every other run of the same seed."""
    root = tmp_path_factory.mktemp("slurm")
    runs = {"whole": Sweep(root, "whole", "0,1,2"), "faults": Sweep(root, "faults", "0,1,2"),
            "preempt": Sweep(root, "preempt", "0", "hydra.launcher.partition=preemptible"),
            "timelimit": Sweep(root, "timelimit", "1", *ONE_MINUTE, "hydra.launcher.max_num_timeout=5"),
            "exhausted": Sweep(root, "exhausted", "2", *ONE_MINUTE, "hydra.launcher.max_num_timeout=0")}
    faults = runs["faults"]
    actions = [
        lambda: fault_mid_run(faults, 0, lambda record: subprocess.run(["scontrol", "requeue", slurm_id(record)],
                                                                       check=True)),
        lambda: fault_mid_run(faults, 1, lambda record: subprocess.run(["scancel", slurm_id(record)], check=True)),
        lambda: fault_mid_run(faults, 2, lambda record: os.kill(job_pid(record["slurm"]["job_id"]), signal.SIGKILL)),
        lambda: fault_mid_run(runs["preempt"], 0, lambda record: preempt(slurm_id(record))),
        # the fault is SLURM's own: the time limit's warning comes 30-60 s after the start
        lambda: fault_mid_run(runs["timelimit"], 1, lambda record: None),
        lambda: fault_mid_run(runs["exhausted"], 2, lambda record: None),
    ]
    errors = []

    def act(action):
        try:
            action()
        except BaseException:  # reported after every sweep has ended
            errors.append(traceback.format_exc())

    threads = [threading.Thread(target=act, args=(a,)) for a in actions]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=SWEEP_TIMEOUT_S)
    ended, rerun, submitted = {}, {}, {}

    def finish(name: str, *rerun_with: str) -> None:  # each rerun starts as soon as its sweep has ended
        ended[name] = runs[name].finish()
        submitted[name] = runs[name].submitted()
        if rerun_with:
            runs[name].start(*rerun_with[1:])
            rerun[name] = runs[name].finish()

    waits = [threading.Thread(target=finish, args=(name, *extra)) for name, extra in (
        ("whole", ("rerun",)), ("faults", ("rerun",)), ("exhausted", ("rerun", "hydra.launcher.timeout_min=10")),
        ("preempt", ()), ("timelimit", ()))]
    for thread in waits:
        thread.start()
    for thread in waits:
        thread.join()
    assert not errors, "\n".join(errors)
    return runs, ended, rerun, submitted["whole"]


def assert_equals_reference(runs: dict, sweep: str, seed: int) -> dict:
    """The run equals the reference run of the same seed, bit for bit, timing columns aside; its record."""
    done, reference = runs[sweep].run_dir(seed), runs["whole"].run_dir(seed)
    pd.testing.assert_frame_equal(pd.read_csv(done / "eval.csv").drop(columns=TIMING),
                                  pd.read_csv(reference / "eval.csv").drop(columns=TIMING))
    pd.testing.assert_frame_equal(pd.read_csv(done / "train.csv"), pd.read_csv(reference / "train.csv"))
    record = runs[sweep].record(seed)
    assert record["status"] == "completed" and record["final_return"] == runs["whole"].record(seed)["final_return"]
    return record


def test_a_sweep_runs_as_one_array_job_with_slurm_ids_in_provenance_and_a_rerun_submits_nothing(sweeps):
    runs, ended, rerun, submitted_before = sweeps
    whole = runs["whole"]
    code, out, err = ended["whole"]
    assert code == 0, err[-3000:]
    assert "sweep finished: 3 jobs, 3 completed" in out
    (array,) = {name.split("_")[0] for name in submitted_before}  # one array job
    records = [whole.record(seed) for seed in range(3)]
    assert {r["status"] for r in records} == {"completed"}
    assert [r["slurm"]["array_job_id"] for r in records] == [array] * 3
    assert sorted(int(r["slurm"]["array_task_id"]) for r in records) == [0, 1, 2]
    assert len({r["slurm"]["job_id"] for r in records}) == 3
    assert {r["torch_threads"] for r in records} == {1}  # threads follows hydra.launcher.cpus_per_task
    code, out, err = rerun["whole"]
    assert code == 0, err[-3000:]
    assert "not launched: 3 jobs already finished (3 completed)" in out and "submitted" not in out
    assert "sweep finished: 3 jobs, 3 skipped" in out
    assert whole.submitted() == submitted_before


def test_a_requeue_a_preemption_and_a_time_limit_each_resume_exactly(sweeps):
    runs, ended, _, _ = sweeps
    for name in ("preempt", "timelimit"):
        code, out, err = ended[name]
        assert code == 0 and "sweep finished: 1 job, 1 completed" in out, (name, err[-3000:])
    requeued = assert_equals_reference(runs, "faults", 0)
    preempted = assert_equals_reference(runs, "preempt", 0)
    timed_out = assert_equals_reference(runs, "timelimit", 1)
    for record, signal_name in ((requeued, "SIGTERM"), (preempted, "SIGTERM"), (timed_out, "SIGUSR2")):
        # SLURM's SIGTERM (requeue, preemption) or USR2 before the time limit stopped an attempt mid-run
        first = next(a for a in record["attempts"] if a["status"] == "interrupted")
        assert first["error"].startswith(f"{signal_name} at step ") and first["start_step"] < first["steps"] < 1000
        assert record["attempts"][-1]["status"] == "completed" and record["restarts"] >= 1
        assert int(record["slurm"]["restart_count"]) >= 1  # SLURM requeued the same job


def test_cancelled_killed_and_out_of_requeue_jobs_end_their_sweeps_with_a_message_and_a_rerun_resumes_them(sweeps):
    runs, ended, rerun, _ = sweeps
    code, out, err = ended["faults"]
    assert code == 1 and "Traceback" not in err, err[-3000:]
    assert "sweep finished: 3 jobs, 1 completed, 2 interrupted" in out
    for seed, state in ((1, "CANCELLED"), (2, "FAILED")):  # scancel, SIGKILL
        assert re.search(rf"{re.escape(str(runs['faults'].run_dir(seed)))}: SLURM job \S+ ended {state} .*; a rerun "
                         r"resumes it from its checkpoint at step \d+", err), err[-3000:]
    assert "Rerun the same command" in err
    code, out, err = ended["exhausted"]
    assert code == 1 and "Traceback" not in err, err[-3000:]
    assert "sweep finished: 1 job, 1 interrupted" in out
    assert re.search(rf"{re.escape(str(runs['exhausted'].run_dir(2)))}: SLURM job \S+ reached its time limit .* with "
                     r"no requeue left \(hydra.launcher.max_num_timeout=0 used up\)", err), err[-3000:]

    code, out, err = rerun["faults"]
    assert code == 0, err[-3000:]
    assert "not launched: 1 job already finished (1 completed)" in out and "submitted 2 jobs" in out
    assert "sweep finished: 3 jobs, 2 completed, 1 skipped" in out
    code, out, err = rerun["exhausted"]  # with a longer time limit
    assert code == 0 and "sweep finished: 1 job, 1 completed" in out, err[-3000:]
    for sweep, seed, how in (("faults", 1, "interrupted"), ("faults", 2, "lost"), ("exhausted", 2, "interrupted")):
        record = assert_equals_reference(runs, sweep, seed)
        assert [a["status"] for a in record["attempts"]] == [how, "completed"], (sweep, seed)


def test_a_node_that_goes_down_under_running_jobs_requeues_them_and_each_resumes_exactly(sweeps):
    """`scontrol update NodeName=localhost State=DOWN` while both jobs of a sweep run, then `State=RESUME`: SLURM
    sends SIGTERM (the runs checkpoint) and requeues the jobs; a requeued job SLURM holds (its launch on the node
    failed: `launch failed requeued held`) is named by the watchdog with `scontrol release`, which an administrator
    (this test) then runs, as it resumes a node SLURM drained; each resumed run equals its uninterrupted twin. It
    runs after the module's other sweeps, whose jobs the down node would interrupt too."""
    runs = sweeps[0]
    runs["nodefail"] = sweep = Sweep(runs["whole"].root, "nodefail", "0,1")
    pids = {}
    stoppers = [threading.Thread(target=lambda seed=seed: pids.update({seed: stop_at_checkpoint(sweep, seed)}))
                for seed in (0, 1)]
    for thread in stoppers:
        thread.start()
    for thread in stoppers:
        thread.join(timeout=SWEEP_TIMEOUT_S)
    assert sorted(pids) == [0, 1], "a run of the sweep was not stopped at its first checkpoint"
    jobs = [slurm_id(sweep.record(seed)) for seed in (0, 1)]
    stop = threading.Event()

    def administrator() -> None:  # brings the node back and releases what SLURM holds, as the watchdog says to
        while not stop.wait(1.0):
            node = subprocess.run(["scontrol", "show", "node", "localhost"], capture_output=True, text=True).stdout
            if re.search(r"State=\S*(DOWN|DRAIN)", node):
                subprocess.run(["scontrol", "update", "NodeName=localhost", "State=RESUME"], capture_output=True)
            listed = subprocess.run(["squeue", "-h", "-o", "%i|%r", f"--jobs={','.join(jobs)}"], capture_output=True,
                                    text=True).stdout
            for line in listed.splitlines():
                job, reason = line.split("|", 1)
                if "held" in reason.lower():
                    subprocess.run(["scontrol", "release", job], capture_output=True)

    subprocess.run(["scontrol", "update", "NodeName=localhost", "State=DOWN", "Reason=rdr-test"], check=True)
    for pid in pids.values():
        continue_when_signalled(pid)
    deadline = time.monotonic() + 60
    while any(subprocess.run(["squeue", "-h", "-j", job, "-o", "%T"], capture_output=True, text=True).stdout.strip()
              == "RUNNING" for job in jobs) and time.monotonic() < deadline:
        time.sleep(0.5)  # SLURM ends the jobs on the down node
    admin = threading.Thread(target=administrator, daemon=True)
    admin.start()
    try:
        code, out, err = sweep.finish()
    finally:
        stop.set()
        admin.join(timeout=10)
        subprocess.run(["scontrol", "update", "NodeName=localhost", "State=RESUME"], capture_output=True)
    assert code == 0 and "sweep finished: 2 jobs, 2 completed" in out, err[-3000:]
    for line in out.splitlines():
        if line.startswith("SLURM holds job"):
            assert "`scontrol release " in line, line
    for seed in (0, 1):
        record = assert_equals_reference(runs, "nodefail", seed)
        assert [a["status"] for a in record["attempts"]] == ["interrupted", "completed"], record["attempts"]
        assert record["attempts"][0]["error"].startswith("SIGTERM at step ")
        assert int(record["slurm"]["restart_count"]) >= 1  # SLURM requeued the same job
