"""A sweep's dry run (rdr/commands/plan.py through the union sweeper): states, run directories and cost estimates of
every job, printed without running or creating anything."""

import io
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import CONF, ROOT, compose_config
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import rdr.loop.train as train
import rdr.run.lifecycle as lifecycle
from rdr.commands import plan, plan_text
from rdr.config import rates
from rdr.config.identity import RunDirectoryConflict
from rdr.messages.wording import duration, number_ranges
from rdr.storage import checkpoint
from rdr.storage.records import RunDirectory
from rdr.storage.run_record import RunRecord, as_record

DRY = "hydra.sweeper.dry_run=true"
SEGMENT = "algo.batch_size=8,algo.hidden=[8],env.max_episode_steps=50"  # Hydra's override_dirname of the extras


def job(root: Path, seed: int | str) -> list[str]:
    return ["algo=td3", "beta=0", "env=nav2d_v1", f"seed={seed}", "budget=smoke", "algo.hidden=[8]",
            "algo.batch_size=8", "env.max_episode_steps=50", "threads=1", "progress=false", f"run_root={root}",
            "sweep=plan"]


def run_dir(root: Path, seed: int) -> Path:
    return root / "plan" / "smoke" / "td3" / "nav2d_v1" / "beta0.0-n1" / SEGMENT / f"seed{seed}"


def compose_job(*overrides: str):
    """A job's config as the sweeper composes it, hydra node included."""
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    """A sweep of seeds 0-3 as a rerun finds it: 0 completed, 1 crashed after its step-200 checkpoint,
    2 never started, 3 holding another configuration (seed 0's record)."""
    root = tmp_path_factory.mktemp("sweep")
    lifecycle.run(compose_config(*job(root, 0)), run_dir(root, 0))
    original = train.Trainer.log_eval

    def crash_at_300(self, *args):
        if self.progress.step == 300:
            raise RuntimeError("injected crash")
        original(self, *args)

    train.Trainer.log_eval = crash_at_300
    try:
        with pytest.raises(RuntimeError, match="injected crash"):
            lifecycle.run(compose_config(*job(root, 1)), run_dir(root, 1))
    finally:
        train.Trainer.log_eval = original
    run_dir(root, 3).mkdir(parents=True)
    shutil.copy(run_dir(root, 0) / "result.json", run_dir(root, 3) / "result.json")
    return root


def tree(root: Path) -> list:
    return sorted((str(p), p.stat().st_mtime_ns) for p in root.rglob("*"))


def test_dry_run_of_a_slurm_sweep_reports_each_job_and_creates_nothing(sweep_dir):
    """Through launch.py under Python 3.14's argparse help check (reproduced in py314_argparse.py), with
    launcher=slurm: its `threads` follows hydra.launcher.cpus_per_task (1 here, where the default is 2 on two
    cores), so seed 0's one-thread run prices the jobs."""
    from rdr.commands import sweep_progress

    sweep_progress.start(sweep_dir / "plan", 2)  # the ledger of an earlier real sweep: a dry run does not report it
    sweep_progress.record(sweep_dir / "plan", {"status": "completed"})
    before = tree(sweep_dir)
    slurm = ["launcher=slurm", "hydra.launcher.cpus_per_task=1", "hydra.launcher.cluster_parallelism=1"]
    args = ["-m", *[o for o in job(sweep_dir, "0,1,2,3") if o != "threads=1"], *slurm, "hydra.sweeper.dry_run=true"]
    code = ("import sys, runpy, py314_argparse; py314_argparse.install(); "
            f"sys.argv = ['launch.py', *{args!r}]; runpy.run_path('launch.py', run_name='__main__')")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "tests")})
    assert done.returncode == 0, done.stderr[-3000:]
    assert tree(sweep_dir) == before and not run_dir(sweep_dir, 2).exists()
    out = done.stdout
    assert checkpoint.peek_step(run_dir(sweep_dir, 1) / "checkpoint.pt") == 200
    assert json.loads((run_dir(sweep_dir, 1) / "result.json").read_text())["steps"] == 300  # not what resumes

    def line(seed):
        (found,) = [x for x in out.splitlines() if f" {run_dir(sweep_dir, seed)}  " in x]
        return found

    completed = json.loads((run_dir(sweep_dir, 0) / "result.json").read_text())
    per_step = completed["torch_threads"] / completed["env_steps_per_s"] / 3600  # CPU-hours per env step
    assert line(0).split()[:3] == ["completed", "-", "CPU-h"]
    assert line(1).split()[:4] == ["resume", "from", "step", "200"]
    assert float(line(1).split()[4]) == pytest.approx(100 * per_step, rel=0.01)
    assert line(2).split()[0] == "new" and float(line(2).split()[1]) == pytest.approx(300 * per_step, rel=0.01)
    assert line(3).split()[:2] == ["conflicting", "config"]
    assert "(1 differing key: seed: stored 0, requested 3)" in line(3)
    assert "sweep finished" not in out
    assert " algo=td3 beta=0 env=nav2d_v1 seed=2 budget=smoke " in line(2)  # the job's overrides
    assert f"[1] measured: median of 2 completed runs of td3 on nav2d_v1 with 1 thread under {sweep_dir}" in out
    assert "[1]" in line(1) and "[1]" in line(2)
    for state in ("new: 1 job", "resume: 1 job", "completed: 1 job", "conflicting config: 1 job, would"):
        assert f"  {state}" in out
    training = 400 * per_step / completed["torch_threads"]
    wall = duration(training + 2 * rates.SLURM_START_S / 3600)  # two jobs one after the other, each started
    share = 2 * rates.SLURM_START_S / 3600 / (training + 2 * rates.SLURM_START_S / 3600)
    assert out.endswith("launcher SLURM (the smaller of array_parallelism 64 and cluster_parallelism 1), 1 job at a "
                        f"time: 2 to run, about {wall} wall-clock; {share:.0%} of it the jobs' starts, "
                        f"{rates.SLURM_START_S:g} s each outside training (rdr/config/rates.py)\n")


SHAPED_JOBS = [  # (job overrides) as a sweep gives them; the first two share a shape
    ["experiment=table1", "algo=darc", "env=hopper", "beta=0.001", "seed=3"],
    ["experiment=table1", "algo=darc", "env=hopper", "beta=0", "seed=4", "budget.total_steps=3000"],
    ["algo=td3", "beta=0", "logger=[csv,tensorboard]", "threads=1", "env.max_episode_steps=50"],
    ["algo=serda", "+algo.base_params.nu=0.2", "algo.hidden=[8]", "sweep=s"],
    ["env=nav2d_v1", "+env.kwargs.goal=[0.1,0.1]", "launcher=slurm", "seed=2"],
    ["algo=cal", "hydra.job.name=other", "seed=1"],  # a hydra key: composed in full
]


def test_a_job_composed_from_its_shape_is_the_config_hydra_composes_for_it(tmp_path):
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    from hydra_plugins.rdr_sweeper.job_configs import JobConfigs

    with initialize_config_dir(str(CONF), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", [DRY, f"run_root={tmp_path}"], RunMode.MULTIRUN)
        configs = JobConfigs(loader, master)
        for job in SHAPED_JOBS + SHAPED_JOBS[:1]:  # the first again: its shape's copy was not changed
            ours, hydras = configs.compose(job), loader.load_sweep_config(master, job)
            assert OmegaConf.to_yaml(ours) == OmegaConf.to_yaml(hydras), job
            assert plan.job_dir(ours) == plan.job_dir(hydras), job
        assert len(configs.shapes) == 4
    assert list(tmp_path.iterdir()) == []


def test_jobs_without_completed_runs_are_priced_from_the_reference_table(tmp_path):
    cfg = compose_job("algo=darc", "threads=1", f"run_root={tmp_path}")
    priced = plan.plan_job(["algo=darc"], cfg)
    assert priced.state == "new" and priced.run_dir == (tmp_path / "default/demo/darc/nav2d_v1/beta0.001-n2/seed0")
    assert priced.rate.source == "reference: darc, 1 thread"
    assert priced.cpu_hours == pytest.approx(10_000 / 23.2 / 3600)  # demo budget at docs/performance.md's rate
    five = rates.reference_rate("gd3", 5, None)
    assert five.source == "reference: darc x 0.123 for gd3 (measured side by side), 2 threads, scaled from 2 to 5 " \
                          "actors"
    assert five.steps_per_s == pytest.approx(39.0 * 0.123 * 2 / 5) and five.threads == 2
    cal = rates.reference_rate("cal", 2, 1)  # CAL has a measured rate of its own, no longer DARC's
    assert cal.steps_per_s == pytest.approx(23.2 * 1.117) and cal.source.startswith("reference: darc x 1.117 for cal")
    assert rates.reference_rate("teen", 5, 1).steps_per_s == pytest.approx(27.0 * 0.444)
    assert rates.reference_rate("cepg", 10, 2).threads == 1  # CMAES was measured on one thread only
    assert rates.reference_rate("not_an_algorithm", 2, 1) is None
    from rdr.algos import REGISTRY

    bases = {base for base, _ in rates.RELATIVE.values()} | set(rates.PROXY.values())
    assert bases <= set(rates.MEASURED_ACTORS) and set(REGISTRY) <= {*rates.MEASURED_ACTORS, *rates.RELATIVE,
                                                                     *rates.PROXY}


def test_totals_and_the_launchers_wall_clock(tmp_path):
    def job_plan(state, hours, step=0):
        rate = rates.Rate(1000 / 3600 / hours, 1, "r") if hours else None
        return plan.JobPlan(("x=1",), tmp_path, state, step, 1000, rate)

    plans = [job_plan("new", 1.0), job_plan("new", 2.0), job_plan("resume", 1.0, step=500),
             job_plan("completed", None), job_plan("conflicting config", None)]
    out = plan_text.format_plan(plans, "joblib", 2)
    assert "  new: 2 jobs, 3 CPU-h" in out and "  resume: 1 job, 0.5 CPU-h" in out
    assert "  completed: 1 job\n" in out and "  conflicting config: 1 job, would be refused" in out
    assert out.endswith("launcher joblib, 2 jobs at a time: 3 to run, about 2 h wall-clock (3.5 h one job at a "
                        "time)")  # the 2 h job
    unknown = plan_text.format_plan([plan.JobPlan(("x=1",), tmp_path, "new", 0, 10, None)], "basic", 1)
    assert "[no rate known]" in unknown and "wall-clock unknown (a job has no rate)" in unknown
    # each job also starts, 900 s: 1.25, 2.25 and 0.75 h; the longest (2.25 h) beats 4.25 h over 2 at once;
    # 0.75 h of the 4.25 in starts
    assert plan_text.wall_clock(plans, "slurm", 2, 900.0).endswith(
        "about 2.25 h wall-clock (4.25 h one job at a time); 18% of it the jobs' starts, 900 s each outside "
        "training (rdr/config/rates.py)")
    assert plan_text.wall_clock(plans, "slurm", 1, 60.0).endswith("about 3.55 h wall-clock")  # 1% starts: unnamed


def test_a_sweep_of_many_short_jobs_is_mostly_their_starts():
    """200 jobs of 300 env steps at 60 steps/s (5 s of training each), 3.8 s to start each, 2 at a time:
    200 x 8.8 s / 2 = 880 s, 3.8 / 8.8 = 43% of it starts; 20 of them: 88 s, 1.5 min."""
    jobs = [plan.JobPlan(("x=1",), Path("/r"), "new", 0, 300, rates.Rate(60.0, 1, "r")) for _ in range(200)]
    starts = "; 43% of it the jobs' starts, 3.8 s each outside training (rdr/config/rates.py)"
    assert plan_text.wall_clock(jobs, "slurm", 2, 3.8).endswith(
        f"200 to run, about 15 min wall-clock (29 min one job at a time){starts}")
    assert plan_text.wall_clock(jobs[:20], "slurm", 2, 3.8).endswith(
        f"20 to run, about 1.5 min wall-clock (2.9 min one job at a time){starts}")
    assert plan_text.wall_clock(jobs, "slurm", 2, 0.0).endswith("about 8.3 min wall-clock (17 min one job at a time)")


def test_durations_read_in_minutes_hours_or_days_and_seeds_as_ranges():
    assert [duration(h) for h in (0.0001, 0.001, 0.0408, 0.5, 5.24, 47, 4950, 4950 / 64, 30_000)] == \
        ["1 s", "4 s", "2.4 min", "30 min", "5.24 h", "47 h", "206 days", "3.22 days", "1,250 days"]
    assert [number_ranges(s) for s in ([0, 1, 2, 3, 4], [4, 0, 1, 2, 5], [3])] == ["0-4", "0-2, 4-5", "3"]


def test_a_big_sweep_is_planned_by_cell_quickly_and_every_job_on_request(tmp_path):
    """Table I through launch.py: 280 jobs in 56 cells of 5 seeds, costs in days, the borrowed rates labelled."""
    command = [sys.executable, str(ROOT / "launch.py"), "-m", "experiment=table1", DRY, f"run_root={tmp_path}"]
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-3000:]
    out = done.stdout
    assert out.startswith("dry run: 280 jobs;") and f"56 cells under {tmp_path / 'table1' / 'paper'} " in out
    cells = [line for line in out.splitlines() if line.endswith("seeds 0-4")]
    assert len(cells) == 56 and all(line.split()[:2] == ["5", "new"] for line in cells), out
    assert " darc/humanoid/beta0.001-n2  seeds 0-4" in out
    assert re.search(r"^  5 new .* CPU-h \[\d+\]\* +darc/humanoid/beta0.001-n2  seeds 0-4$", out, re.M), out
    assert re.search(r"^  5 new .* CPU-h \[\d+\] +darc/halfcheetah/beta0.001-n2  seeds 0-4$", out, re.M), out
    assert "  * borrowed: the reference was measured on HalfCheetah-v5 only, not on Hopper-v5, Humanoid-v5, " \
           "Walker2d-v5" in out
    assert re.search(r"launcher basic, 1 job at a time: 280 to run, about \d+ days wall-clock$", out.strip())
    assert "e+" not in out and "seed0" not in out and "settotalmass" not in done.stderr + out
    assert list(tmp_path.iterdir()) == []
    every = subprocess.run([*command, "hydra.sweeper.list_jobs=true"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=600)
    assert every.returncode == 0 and len(re.findall(r"^  new .*/seed\d  ", every.stdout, re.M)) == 280


def test_launcher_parallelism_comes_from_the_launcher_config():
    from rdr.config.schema import cpu_count

    cores = cpu_count()
    for launcher, expected in [(None, ("basic", 1, 0.0)), ("local", ("joblib", cores, 0.0)),
                               ("submitit_local", ("submitit (local)", cores, rates.PROCESS_START_S))]:
        cfg = compose_job(*([f"launcher={launcher}"] if launcher else []))
        assert plan.launcher_parallelism(cfg.hydra, 100) == expected
    name, n, start_s = plan.launcher_parallelism(compose_job("launcher=slurm").hydra, 100)
    assert n == 64 and "cluster_parallelism, the jobs your cluster runs for you at once, is not set" in name
    assert start_s == rates.SLURM_START_S
    cfg = compose_job("launcher=slurm", "hydra.launcher.cluster_parallelism=40")
    assert plan.launcher_parallelism(cfg.hydra, 100) == (
        "SLURM (the smaller of array_parallelism 64 and cluster_parallelism 40)", 40, rates.SLURM_START_S)


def test_a_locked_run_directory_reads_as_running_now(tmp_path):
    directory = RunDirectory(tmp_path)
    assert not plan.is_busy(tmp_path)
    with directory.lock():
        assert plan.is_busy(tmp_path)
        assert plan.job_state(directory, {})[0] == plan.BUSY
    assert not plan.is_busy(tmp_path)


def test_peek_step_reads_a_checkpoints_step(tmp_path):
    state = {"progress": {"step": 1234, "episode": 3}, "agent": {"w": torch.ones(1000)}}
    (tmp_path / "checkpoint.pt").write_bytes(checkpoint.encode({"step": 1234}, state))
    assert checkpoint.peek_step(tmp_path / "checkpoint.pt") == 1234
    _, payload = checkpoint.read(tmp_path / "checkpoint.pt")
    assert math.isclose(torch.load(io.BytesIO(payload), weights_only=True)["agent"]["w"].sum(), 1000)


def test_diverged_runs_and_retry_are_planned_as_a_rerun_decides_them(sweep_dir, tmp_path):
    """run()'s skip_reason: a diverged run is skipped unless retry is given; retry=restart trains from step 0."""
    record = json.loads((run_dir(sweep_dir, 0) / "result.json").read_text())
    identity = record["identity"]
    diverged = RunDirectory(tmp_path)
    diverged.write_result(as_record({**record, "status": "diverged", "steps": 200,
                                     "error": "Diverged: critic_loss nan"}))
    assert plan.job_state(diverged, identity)[:2] == (plan.DIVERGED, 200)
    assert plan.job_state(diverged, identity, "diverged")[:2] == (plan.NEW, 0)  # no checkpoint to resume from
    interrupted = RunDirectory(run_dir(sweep_dir, 1))
    interrupted_identity = json.loads(interrupted.result_path.read_text())["identity"]
    assert plan.job_state(interrupted, interrupted_identity)[:2] == (plan.RESUME, 200)
    assert plan.job_state(interrupted, interrupted_identity, "restart") == (
        plan.NEW, 0, "retry=restart: starts again from step 0")
    completed = RunDirectory(run_dir(sweep_dir, 0))
    assert plan.job_state(completed, identity, "restart")[0] == plan.COMPLETED  # completed runs are never retrained


def test_a_conflicting_job_names_every_key_that_differs_as_the_refusal_does(sweep_dir):
    directory = RunDirectory(run_dir(sweep_dir, 0))
    identity = json.loads(directory.result_path.read_text())["identity"]
    other = {**identity, "beta": 0.5, "seed": 7, "budget": {**identity["budget"], "total_steps": 9, "eval_every": 3}}
    state, _, detail = plan.job_state(directory, other)
    refusal = pytest.raises(RunDirectoryConflict, directory.check_identity, other).value
    differing = [line.strip() for line in str(refusal).splitlines()[1:-1]]
    assert state == plan.CONFLICT and len(differing) == 4
    assert detail == "4 differing keys: " + "; ".join(differing)
    assert "beta: stored 0.0, requested 0.5" in detail and "budget.total_steps: stored 300, requested 9" in detail


def test_completed_runs_price_only_jobs_of_their_algorithm_task_and_thread_count(sweep_dir):
    same = plan.plan_job([], compose_job(*job(sweep_dir, 2)))  # one thread, as seed 0's run
    assert same.rate.source == f"measured: median of 2 completed runs of td3 on nav2d_v1 with 1 thread under " \
                               f"{sweep_dir}"
    two = plan.plan_job([], compose_job(*[o for o in job(sweep_dir, 2) if o != "threads=1"], "threads=2"))
    assert two.rate.source == "reference: td3, 2 threads"
    # each attempt counts at its own thread count; a record from before attempts were kept, as its one attempt
    resumed = completed_record(attempts=[attempt(torch_threads=1, start_step=0, steps=150, wall_time_s=10.0),
                                         attempt(torch_threads=2, start_step=100, steps=300, wall_time_s=5.0),
                                         attempt(torch_threads=2, start_step=300, steps=300, wall_time_s=0.0)])
    assert plan.rates_by_threads(resumed) == {1: 15.0, 2: 40.0}
    old = completed_record(steps=125, wall_time_s=10.0, env_steps_per_s=12.5, torch_threads=2)
    assert plan.rates_by_threads(old) == {2: 12.5}


def completed_record(**keys) -> RunRecord:
    """A completed record that holds only `keys` of those rates_by_threads reads (null elsewhere)."""
    return as_record({"status": "completed", **keys})


def attempt(**keys) -> dict:
    """An entry of a record's attempts that holds only `keys` of those rates_by_threads reads."""
    return {"started_at": None, "hostname": None, "slurm": None, "torch_threads": None, "finished_at": None,
            "status": "completed", "start_step": 0, "steps": 0, "wall_time_s": None, "env_steps_per_s": None, **keys}


def test_a_run_records_the_threads_it_ran_with_not_torchs_default(tmp_path):
    before = torch.get_num_threads()
    torch.set_num_threads(2)  # torch's default on two cores; the run asks for one
    try:
        lifecycle.run(compose_config(*job(tmp_path, 0)), tmp_path / "run")
    finally:
        torch.set_num_threads(before)
    record = json.loads((tmp_path / "run" / "result.json").read_text())
    assert record["torch_threads"] == 1 and [a["torch_threads"] for a in record["attempts"]] == [1]


def test_a_record_written_with_torchs_default_is_priced_at_its_configured_threads():
    """Records written before the run applied `threads` ahead of recording it: a threads=1 run said 2."""
    old = {"config": {"threads": 1}, "torch_threads": 2,
           "attempts": [attempt(torch_threads=2, start_step=0, steps=100, wall_time_s=10.0)]}
    assert plan.rates_by_threads(completed_record(**old)) == {1: 10.0}
    assert plan.rates_by_threads(completed_record(**{**old, "attempts": []})) == {}  # no rate at the top level either
    legacy = completed_record(config={"threads": None}, steps=50, wall_time_s=10.0, env_steps_per_s=5.0,
                              torch_threads=2)
    assert plan.rates_by_threads(legacy) == {2: 5.0}


def test_a_slurm_sweep_may_ask_for_cuda_from_a_machine_without_one_and_plans_it_as_run_would(sweep_dir):
    """The jobs train on the cluster's GPU nodes: the sweeper checks device=cuda's spelling, the job its GPU. A
    CPU run is no completed run of a CUDA job (run() refuses it), so the sweep would launch it, not skip it."""
    from rdr.setup.validation import ConfigError, check_composed

    cuda = compose_job(*job(sweep_dir, 0), "device=cuda", "launcher=slurm")
    check_composed(cuda, device_here=False)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="device='cuda', but this torch build sees no CUDA device"):
            check_composed(cuda)
    planned = plan.plan_job([], cuda, priced=False)
    assert planned.state == plan.CONFLICT and "device_type" in planned.detail
    assert plan.plan_job([], compose_job(*job(sweep_dir, 0)), priced=False).state == plan.COMPLETED
