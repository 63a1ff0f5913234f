"""launcher=slurm: hydra-submitit-launcher's SLURM launcher, with a watchdog over the jobs it waits for.

The plugin submits a sweep as one array job and then waits for each job's result file, asking `sacct` for
job states now and then. Without accounting (no slurmdbd: sacct fails) and for any job that dies without
writing its result (scancel, SIGKILL, the OOM killer, a node failure, a preemption under PreemptMode=CANCEL,
a time limit reached without its warning signal), it waits forever. And a job whose requeues are used up
returns submitit's UncompletedJobError, which ended the sweep with a traceback and no closing count.

This launcher submits exactly as the plugin does, then waits with a watchdog instead:

- every `poll_s` seconds one `squeue --states=all` call gives every job's state (squeue works without
  accounting; a job it no longer lists has ended: finished jobs are kept MinJobAge seconds, 300 by default);
- a job that SLURM reports ended (COMPLETED, CANCELLED, FAILED, TIMEOUT, OUT_OF_MEMORY, NODE_FAIL,
  PREEMPTED, ...) or no longer knows, and whose result file has not appeared `result_wait_s` seconds later
  (a shared filesystem can lag), is given up: its line names the SLURM state, the run directory and where
  a rerun resumes it (rdr.commands.plan's decision, as the dry run prints it);
- a job that comes back with submitit's UncompletedJobError (its time limit hit with no requeue left) is
  reported the same way, without the traceback;
- a job SLURM holds (JobHeldAdmin, a requeue hold) is named once with the command that releases it.

The sweep then ends with the closing count per status and one message listing every job that did not
finish; `python -m analysis status` shows the same runs as interrupted. Chosen over a bounded wait alone
(how long would be safe for a 48-hour job?) and over sacct (needs accounting, which small clusters and
this project's CI lack): squeue answers on every SLURM, and the result file stays the only sign of success.
"""

# No `from __future__ import annotations`: Hydra's plugin scanner runs this module before it is in
# sys.modules, where dataclasses would look string annotations up.
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import CompactHydraException
from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf, SlurmQueueConf
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import SlurmLauncher
from omegaconf import OmegaConf

from hydra_plugins.rdr_slurm.results import ResultRefused, job_result
from rdr.messages.wording import plural

# States of a job that will not run again by itself (squeue's %T); anything else may still run or requeue.
ENDED = {"BOOT_FAIL", "CANCELLED", "COMPLETED", "DEADLINE", "FAILED", "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED",
         "REVOKED", "SPECIAL_EXIT", "TIMEOUT"}
WHY = {"CANCELLED": "scancel, or an administrator", "FAILED": "its process died: SIGKILL, a crash, or the job script",
       "OUT_OF_MEMORY": "over its memory: raise hydra.launcher.mem_gb",
       "TIMEOUT": "its time limit, before the warning signal was handled: raise hydra.launcher.timeout_min",
       "PREEMPTED": "preempted, and the partition's PreemptMode does not requeue",
       "NODE_FAIL": "its node failed", None: "SLURM no longer lists it"}


@dataclass
class RdrSlurmQueueConf(SlurmQueueConf):
    _target_: str = "hydra_plugins.rdr_slurm.slurm_launcher.RdrSlurmLauncher"
    # How many jobs the cluster runs for you at once (partition, QOS or account limits, free nodes); the dry
    # run's wall-clock uses the smaller of this and array_parallelism. null: not known, array_parallelism.
    cluster_parallelism: Optional[int] = None  # noqa: UP045 (OmegaConf 2.3 reads typing.Optional)
    poll_s: float = 30.0  # seconds between two squeue calls of the watchdog
    result_wait_s: float = 60.0  # after SLURM says a job ended, how long its result file may take to appear


ConfigStore.instance().store(group="hydra/launcher", name="rdr_slurm", node=RdrSlurmQueueConf, provider="rdr")


class SweepIncomplete(RuntimeError, CompactHydraException):
    """Jobs of the sweep ended without finishing their run; Hydra prints the message without a traceback."""


@dataclass
class JobState:
    state: str
    reason: str


def squeue_states(job_ids: set[str]) -> Optional[dict[str, JobState]]:  # noqa: UP045
    """{job id as submitit names it (123, or 123_4 for an array task): its state} for the jobs and arrays
    in `job_ids`, every array task on its own line; jobs SLURM no longer knows are absent. None when squeue
    itself failed (the controller did not answer): nothing can be concluded then."""
    command = ["squeue", "--noheader", "--array", "--states=all", "--format=%i|%T|%r", f"--jobs={','.join(job_ids)}"]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if done.returncode != 0:
        return {} if "Invalid job id" in done.stderr else None
    return parse_squeue(done.stdout)


def parse_squeue(text: str) -> dict[str, JobState]:
    states = {}
    for line in text.splitlines():
        parts = line.strip().split("|")
        if len(parts) == 3:
            states[parts[0]] = JobState(parts[1], parts[2])
    return states


class RdrSlurmLauncher(SlurmLauncher):
    def __init__(self, cluster_parallelism: Optional[int] = None, poll_s: float = 30.0,  # noqa: UP045
                 result_wait_s: float = 60.0, **params: Any) -> None:
        super().__init__(**params)
        self.poll_s, self.result_wait_s = float(poll_s), float(result_wait_s)

    def launch(self, job_overrides, initial_job_idx: int) -> list[JobReturn]:
        """Submit the jobs as hydra-submitit-launcher does (one array), then wait with the watchdog."""
        import submitit

        assert self.config is not None and job_overrides
        params = dict(self.params)
        executor = submitit.AutoExecutor(cluster="slurm", folder=params.pop("submitit_folder"),
                                         slurm_max_num_timeout=params.pop("max_num_timeout"))
        shared = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(**{k if k in shared else f"slurm_{k}": v for k, v in params.items()})
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:
            os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))
        job_params = [(list(overrides), "hydra.sweep.dir", initial_job_idx + i, f"job_id_for_{initial_job_idx + i}",
                       Singleton.get_state()) for i, overrides in enumerate(job_overrides)]
        jobs = executor.map_array(self, *zip(*job_params))
        print(f"submitted {plural(len(jobs), 'job')} to SLURM as job {jobs[0].job_id.split('_')[0]}; their logs: "
              f"{jobs[0].paths.folder.parent}", flush=True)
        return Watch(self, jobs, [list(o) for o in job_overrides], sweep_dir).wait()


class Watch:
    """One launch's jobs while the launcher waits for them: their results, or the watchdog's verdict."""

    def __init__(self, launcher: RdrSlurmLauncher, jobs: list, job_overrides: list[list[str]], sweep_dir: Path):
        self.launcher, self.jobs, self.job_overrides, self.sweep_dir = launcher, jobs, job_overrides, sweep_dir
        self.returns: dict[int, JobReturn] = {}
        self.lost: dict[int, str] = {}  # job index -> the message naming its run and where a rerun takes it
        self.started = time.monotonic()

    def wait(self) -> list[JobReturn]:
        """Each job's JobReturn once its result file appears, or once the watchdog gives it up."""
        ended_since: dict[int, float] = {}
        held: set[int] = set()
        arrays = {job.job_id.split("_")[0] for job in self.jobs}
        next_poll = 0.0
        while len(self.returns) < len(self.jobs):
            for i, job in enumerate(self.jobs):
                if i not in self.returns and job.paths.result_pickle.exists():
                    self.returns[i] = self.finished(i)
            now = time.monotonic()
            if len(self.returns) < len(self.jobs) and now >= next_poll:
                next_poll = now + self.launcher.poll_s
                states = squeue_states(arrays)
                for i, job in enumerate(self.jobs):
                    if i in self.returns or states is None:
                        continue
                    state = states.get(job.job_id)
                    if state is not None and state.state not in ENDED:
                        ended_since.pop(i, None)
                        if i not in held and ("Held" in state.reason or "HOLD" in state.state):
                            held.add(i)
                            print(f"SLURM holds job {job.job_id} ({state.state}, {state.reason}): "
                                  f"`scontrol release {job.job_id}` lets it run, `scancel {job.job_id}` gives it up",
                                  flush=True)
                    elif now - ended_since.setdefault(i, now) >= self.launcher.result_wait_s:
                        why = f"ended {state.state} ({WHY.get(state.state, state.reason)})" if state else \
                            f"ended ({WHY[None]})"
                        self.returns[i] = self.give_up(i, f"SLURM job {job.job_id} {why} without a result; its log: "
                                                          f"{job.paths.stderr}")
            time.sleep(1.0)
        if self.lost:
            error = SweepIncomplete(
                f"{len(self.lost)} of {plural(len(self.jobs), 'job')} ended without finishing their run:\n"
                + "\n".join(f"  {message}" for message in self.lost.values())
                + "\nRerun the same command: completed runs are skipped, and these resume where they stopped.")
            for i in self.lost:
                self.returns[i].return_value = error
        return [self.returns[i] for i in range(len(self.jobs))]

    def finished(self, i: int) -> JobReturn:
        """The job's own JobReturn; a job submitit gave up on (no requeue left after a time limit, or an error
        outside the run) is reported as lost."""
        from submitit.core.utils import UncompletedJobError

        job = self.jobs[i]
        try:
            ret = job_result(job, self.job_overrides[i])  # the run's JobReturn: its process counted it in the ledger
        except UncompletedJobError as err:  # raised outside the run (a signal before it started)
            ret, error = None, err
        except ResultRefused as err:  # writable by others, or damaged: the ledger has the job from its process
            return self.give_up(i, str(err), counted=True)
        else:
            error = ret._return_value if ret.status == JobStatus.FAILED else None
        if not isinstance(error, UncompletedJobError):
            return ret
        params = self.launcher.params
        if "timed-out" in str(error):
            reason = (f"SLURM job {job.job_id} reached its time limit (hydra.launcher.timeout_min="
                      f"{params.get('timeout_min')}) with no requeue left (hydra.launcher.max_num_timeout="
                      f"{params.get('max_num_timeout')} used up); raise either so the run can finish")
        else:
            lines = str(error).strip().splitlines()
            reason = f"SLURM job {job.job_id} failed outside the run ({lines[-1] if lines else error}); its log: " \
                     f"{job.paths.stderr}"
        given_up = self.give_up(i, reason, counted=ret is not None)
        return ret if ret is not None else given_up

    def give_up(self, i: int, reason: str, counted: bool = False) -> JobReturn:
        """Record a job that ended without finishing its run: in the ledger (unless its own process already
        counted it), one line on the terminal, and a failed JobReturn."""
        from hydra_plugins.rdr_sweeper.union_sweeper import job_hydra_config
        from rdr.commands import sweep_progress
        from rdr.commands.plan import NEW, RESUME, plan_job

        overrides = self.job_overrides[i]
        cfg = self.launcher.hydra_context.config_loader.load_sweep_config(self.launcher.config, list(overrides))
        with job_hydra_config(cfg):
            plan = plan_job(overrides, cfg, priced=False)
        if plan.state == RESUME:
            then = f"a rerun resumes it from its checkpoint at step {plan.step}"
        elif plan.state == NEW:
            then = "a rerun trains it from step 0 (it left no checkpoint)"
        else:
            then = f"a rerun finds it {plan.state_text}" + (f" ({plan.detail})" if plan.detail else "")
        self.lost[i] = f"{sweep_progress.shown(plan.run_dir)}: {reason}; {then}"
        wall = time.monotonic() - self.started
        if counted:
            done, total = sweep_progress.count(self.sweep_dir)
        else:
            done, total = sweep_progress.record(self.sweep_dir, {"run_dir": str(plan.run_dir), "status": "interrupted",
                                                           "final_return": None, "wall_s": wall})
        print(sweep_progress.job_line(done, total, "interrupted", None, wall, sweep_progress.shown(plan.run_dir))
              + f"\n    {reason}; {then}", flush=True)
        ret = JobReturn(overrides=list(overrides), status=JobStatus.FAILED)
        ret.return_value = SweepIncomplete(self.lost[i])  # replaced by the whole list once every job is in
        return ret
