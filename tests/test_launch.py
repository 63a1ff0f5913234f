"""launch.py as a user runs it: config composition, a real -m sweep in a subprocess, and learning."""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import CONF, SMOKE, compose_config
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from benchmarks.random_policy import random_returns
from rdr.algos import REGISTRY
from rdr.config.identity import RUNTIME_KEYS, unsegmented_keys
from rdr.envs import validate_env
from rdr.setup.validation import check_budget

ROOT = Path(__file__).resolve().parents[1]


def group(name: str) -> list[str]:
    return sorted(p.stem for p in (CONF / name).glob("*.yaml"))


# Small networks keep the subprocess runs to seconds; as command-line overrides they add one run-path segment.
# Small networks, and the final trajectories from the task's start only (a runtime key: no path segment);
# recording them from 4 starts was a third of a smoke run's time.
SMALL = ["algo.hidden=[16]", "algo.batch_size=16", "trajectory_starts=0"]
SMALL_SEGMENT = "algo.batch_size=16,algo.hidden=[16]"


def launch(*args: str, cwd: Path, umask: int | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, str(ROOT / "launch.py"), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600,
                          preexec_fn=None if umask is None else lambda: os.umask(umask))


@pytest.mark.parametrize("algo", group("algo"))
def test_every_algorithm_config_composes_into_its_schema(algo):
    cfg = OmegaConf.to_object(compose_config(f"algo={algo}", "beta=0"))
    assert type(cfg.algo) is REGISTRY[cfg.algo.name].config_class


@pytest.mark.parametrize("env", group("env"))
def test_every_task_config_composes_and_names_a_valid_task(env):
    cfg = OmegaConf.to_object(compose_config(f"env={env}"))
    assert cfg.env.name == env
    validate_env(cfg.env.id, cfg.env.task_mode, cfg.env.kwargs)


@pytest.mark.parametrize("budget", group("budget"))
def test_every_budget_composes_and_is_consistent(budget):
    cfg = OmegaConf.to_object(compose_config(f"budget={budget}"))
    check_budget(cfg.budget)
    assert cfg.budget.name == budget


def test_paper_budget_is_the_papers_protocol():
    b = compose_config("budget=paper").budget
    assert (b.total_steps, b.start_steps, b.eval_every, b.eval_episodes, b.final_window) == (
        1_000_000, 10_000, 10_000, 10, 100_000)


def test_per_task_values_come_from_the_algo_env_group():
    assert compose_config("env=hopper").algo.nu == 0.15
    assert compose_config("env=humanoid").algo.nu == 0.05
    assert compose_config("env=nav2d_v1").algo.nu == 0.1


@pytest.mark.parametrize("override", ["algo.nuu=1", "seed=abc", "beta=high", "budgett=paper", "env.horizon=5"])
def test_misspelt_keys_and_wrong_types_fail_at_compose_time(override):
    with pytest.raises(ConfigCompositionException):
        compose_config(override)


def test_sweep_runs_every_job_into_its_own_directory_and_a_rerun_skips_them(tmp_path):
    args = ["-m", "algo=darc", "env=nav2d_v1,nav2d_v2", "beta=0,0.001", "seed=0,1", "budget=smoke", *SMALL,
            f"run_root={tmp_path}", "progress=false"]
    done = launch(*args, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    results = sorted((tmp_path / "default").rglob("result.json"))
    assert len(results) == 8
    records = [json.loads(p.read_text()) for p in results]
    assert {r["status"] for r in records} == {"completed"}
    assert {(r["env"], r["beta"], r["seed"]) for r in records} == {
        (e, b, s) for e in ("nav2d_v1", "nav2d_v2") for b in (0.0, 0.001) for s in (0, 1)}
    run = tmp_path / "default" / "smoke" / "darc" / "nav2d_v2" / "beta0.001-n2" / SMALL_SEGMENT / "seed1"
    assert (run / ".hydra" / "overrides.yaml").exists() and (run / "eval.csv").exists()
    assert not (run / ".hydra_pending").exists()
    assert [f"[{k}/8] completed" in done.stdout for k in range(1, 9)] == [True] * 8  # live progress lines
    again = launch(*args, cwd=tmp_path)  # the sweeper launches none of them: run() would only skip them
    assert again.returncode == 0 and "skipped:" not in again.stdout and "[1/8]" not in again.stdout
    assert "not launched: 8 jobs already finished (8 completed)" in again.stdout
    assert "sweep finished: 8 jobs, 8 skipped" in again.stdout


def test_a_run_directory_of_another_config_is_refused_by_launch(tmp_path):
    common = [f"run_root={tmp_path}", "progress=false", *SMALL]
    assert launch("budget=smoke", *common, cwd=tmp_path).returncode == 0
    first = tmp_path / "default" / "smoke" / "darc" / "nav2d_v1" / "beta0.001-n2" / SMALL_SEGMENT / "seed0"
    before = sorted((p, p.stat().st_mtime_ns) for p in tmp_path.rglob("*") if p.is_file())
    other = launch("budget=smoke", "budget.total_steps=400", *common, cwd=tmp_path)
    assert other.returncode == 0  # another override: its own directory
    # An explicit run directory that holds another configuration's run
    refused = launch("budget=smoke", "budget.total_steps=400", f"hydra.run.dir='{first}'", *common, cwd=tmp_path)
    assert refused.returncode != 0
    assert "already holds a run of another configuration" in refused.stderr
    assert "budget.total_steps: stored 300, requested 400" in refused.stderr
    after = sorted((p, p.stat().st_mtime_ns) for p in tmp_path.rglob("*") if p.is_file()
                   if "total_steps" not in str(p))
    assert [(p, t) for p, t in after if not p.name.endswith(".log")] == [
        (p, t) for p, t in before if not p.name.endswith(".log")]


def test_the_quick_start_in_the_readmes_order_meets_no_refusal(tmp_path):
    """README: `python launch.py budget=smoke`, the default run (`python launch.py`, demo budget), the help page's
    sweep `-m algo=darc,cal beta=0,0.001 seed=0,1,2` (here at the smoke budget, seed 0: its job darc, beta=0.001,
    seed 0 is the first run's), then the 5-seed sweep `-m algo=darc,cal beta=0.01,0.001,0.0001 seed=0,1,2,3,4`.
    The demo-budget commands are dry runs (10k steps a run): each of their jobs must be new, none a conflict."""
    common = [*SMALL, "progress=false"]
    smoke = launch("budget=smoke", *common, cwd=tmp_path)
    assert smoke.returncode == 0, smoke.stderr[-3000:]
    card = launch("-m", "algo=darc,cal", "beta=0,0.001", "seed=0", "budget=smoke", *common, cwd=tmp_path)
    assert card.returncode == 0 and "sweep finished: 4 jobs, 3 completed, 1 skipped" in card.stdout, card.stderr
    five = launch("-m", "algo=darc,cal", "beta=0.01,0.001,0.0001", "seed=0,1,2,3,4", *common,
                  "hydra.sweeper.dry_run=true", cwd=tmp_path)
    assert five.returncode == 0, five.stderr[-3000:]
    assert "totals:\n  new: 30 jobs" in five.stdout and "conflict" not in five.stdout
    default = tmp_path / "runs" / "default" / "demo" / "darc" / "nav2d_v1" / "beta0.001-n2" / SMALL_SEGMENT / "seed0"
    cell = f"{default.parent.relative_to(tmp_path / 'runs' / 'default' / 'demo')}  seeds 0-4"  # 30 jobs: by cell
    assert any(line.split()[:2] == ["5", "new"] and line.endswith(cell) for line in five.stdout.splitlines())
    assert len(list((tmp_path / "runs" / "default" / "smoke").rglob("result.json"))) == 4
    assert not (tmp_path / "runs" / "default" / "demo").exists()


def test_darc_with_rdr_learns_2dnav_v1(tmp_path):
    """A short run must beat a uniformly random policy by a wide margin (random: about -1250)."""
    done = launch("budget=demo", "algo.hidden=[64,64]", "budget.total_steps=3000", "budget.start_steps=1000",
                  "budget.eval_every=500", "budget.final_window=1000", "budget.eval_episodes=1", "threads=1",
                  f"run_root={tmp_path}", "progress=false", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(next(tmp_path.rglob("result.json")).read_text())
    random_return = float(np.mean(random_returns("RDR/Nav2D-v1", episodes=3, seed=100)))
    assert random_return < -1000
    assert result["final_return"] > 0.2 * random_return  # at least 5x closer to the goal on average


def test_a_sweep_with_one_bad_job_runs_nothing(tmp_path):
    refused = launch("-m", "algo=darc,td3", "beta=0,0.001", "budget=smoke", f"run_root={tmp_path}", cwd=tmp_path)
    assert refused.returncode != 0
    assert "1 of 4 jobs of this sweep are invalid; nothing was run" in refused.stderr
    assert "algo=td3 beta=0.001" in refused.stderr and "RDR compares an actor" in refused.stderr
    assert not list(tmp_path.rglob("result.json"))


def test_a_sweep_with_a_non_finite_float_or_a_bad_seed_runs_nothing(tmp_path):
    refused = launch("-m", "beta=0.001,inf", "seed=0,-1", "budget=smoke", f"run_root={tmp_path}", cwd=tmp_path)
    assert refused.returncode != 0
    assert "3 of 4 jobs of this sweep are invalid; nothing was run" in refused.stderr
    assert "beta=inf: must be a finite number" in refused.stderr
    assert "seed=-1: a seed must be an integer in [0, 4294967295]" in refused.stderr
    assert not list(tmp_path.rglob("result.json"))


def test_sweeping_only_a_runtime_key_is_refused_before_launch(tmp_path):
    """budget.checkpoint_every=100,300 is one experiment in one directory: run in parallel the second job would be
    refused as busy, one after the other skipped with the first one's settings; the sweep is refused up front."""
    done = launch("-m", "budget.checkpoint_every=100,300", "budget=smoke", *SMALL, f"run_root={tmp_path}",
                  "progress=false", cwd=tmp_path)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    run = tmp_path / "default" / "smoke" / "darc" / "nav2d_v1" / "beta0.001-n2" / SMALL_SEGMENT / "seed0"
    assert (f"would train in one run directory; nothing was run:\n  {run}\n    budget.checkpoint_every=100"
            in done.stderr)
    assert not (tmp_path / "default").exists()


def test_every_runtime_only_key_is_left_out_of_the_run_path():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", return_hydra_config=True)
    excluded = cfg.hydra.job.config.override_dirname.exclude_keys
    assert excluded == unsegmented_keys()  # conf/config.yaml asks rdr.config.identity through its resolver
    assert set(RUNTIME_KEYS) <= set(excluded)


def test_sweeping_any_other_key_gives_each_value_its_own_directory(tmp_path):
    done = launch("-m", "algo.nu=0.1,0.3", "budget=smoke", "budget.total_steps=200", f"run_root={tmp_path}",
                  "progress=false", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    base = tmp_path / "default" / "smoke" / "darc" / "nav2d_v1" / "beta0.001-n2"
    assert sorted(p.name for p in base.iterdir()) == ["algo.nu=0.1,budget.total_steps=200",
                                                     "algo.nu=0.3,budget.total_steps=200"]


def test_a_diverging_job_does_not_touch_the_others_and_status_reports_it(tmp_path):
    done = launch("-m", "algo.critic_lr=0.001,1e30", "algo.hidden=[16]", "budget=smoke", f"run_root={tmp_path}",
                  "progress=false", cwd=tmp_path)
    assert done.returncode != 0  # Hydra reports the failed job after running the whole batch
    statuses = {p.parent.parent.name: json.loads(p.read_text())["status"]
                for p in (tmp_path / "default").rglob("result.json")}
    assert statuses == {"algo.critic_lr=0.001,algo.hidden=[16]": "completed",
                        "algo.critic_lr=1e+30,algo.hidden=[16]": "diverged"}
    report = subprocess.run([sys.executable, "-m", "analysis", "status", str(tmp_path / "default")], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert "diverged" in report.stdout and "completed" in report.stdout


def test_submitit_local_runs_the_slurm_code_path(tmp_path):
    """... under a umask of 000, creating nothing that group or others can write (sweep folder, .submitit folders
    and pickles, run directories and their files), and the result pickles it loaded were its own."""
    done = launch("-m", "launcher=submitit_local", "seed=0,1", "budget=smoke", *SMALL, f"run_root={tmp_path}",
                  "progress=false", cwd=tmp_path, umask=0)
    assert done.returncode == 0, done.stderr[-2000:]
    created = [tmp_path / "default", *(tmp_path / "default").rglob("*")]
    assert len(created) > 40 and any(p.suffix == ".pkl" for p in created)
    assert [p for p in created if p.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH)] == []
    records = [json.loads(p.read_text()) for p in (tmp_path / "default").rglob("result.json")]
    assert sorted(r["seed"] for r in records) == [0, 1] and {r["status"] for r in records} == {"completed"}
    assert {r["torch_threads"] for r in records} == {1}
    assert list((tmp_path / "default" / ".submitit").iterdir())
    assert "sweep finished: 2 jobs, 2 completed" in done.stdout  # the job lines are in the jobs' own logs


def test_slurm_launcher_defaults_compose():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=["launcher=slurm", "hydra.launcher.partition=long"],
                      return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher") and launcher.partition == "long"
    assert launcher.max_num_timeout > 0 and launcher.signal_delay_s >= 60 and launcher.cpus_per_task == 2


@pytest.mark.parametrize(("user_env", "expected"), [({}, "PASSIVE"), ({"OMP_WAIT_POLICY": "ACTIVE"}, "ACTIVE"),
                                                    ({"GOMP_SPINCOUNT": "1000"}, None)])
def test_launch_sets_the_openmp_wait_policy_unless_the_user_did(user_env, expected):
    """... and cuBLAS's reproducible workspace, which like the policy must be set before torch (CUDA) starts."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "CUBLAS_WORKSPACE_CONFIG")} | user_env
    probe = ("import os, sys; import launch; print(os.environ.get('OMP_WAIT_POLICY'), 'torch' in sys.modules, "
             "os.environ.get('CUBLAS_WORKSPACE_CONFIG'))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == [str(expected), "True", ":4096:8"]


def test_conf_config_yaml_sets_only_what_differs_from_the_schema():
    """rdr.config.schema.Config owns the top-level defaults (Hydra's structured-config idiom); conf/config.yaml sets
    only a key whose value differs from the schema's (threads: the launch's own default)."""
    import dataclasses

    from rdr.config.schema import Config

    schema = {f.name: f.default for f in dataclasses.fields(Config)}
    here = {key: value for key, value in OmegaConf.to_container(OmegaConf.load(CONF / "config.yaml")).items()
            if key not in ("defaults", "hydra")}
    assert set(here) <= set(schema)
    repeated = [key for key, value in here.items() if schema[key] == value]
    assert repeated == [], (f"conf/config.yaml repeats the schema's default of {repeated}: leave it to "
                            "rdr/config/schema.py")


def test_runs_default_to_two_threads_and_parallel_launchers_to_one(monkeypatch):
    import rdr.config.schema

    assert compose_config().threads == min(2, rdr.config.schema.cpu_count())
    assert compose_config("launcher=local").threads == 1
    monkeypatch.setattr(rdr.config.schema, "cpu_count", lambda: 1)
    assert compose_config().threads == 1


def test_a_sweep_folder_that_cannot_be_written_is_the_storage_message_before_any_job(tmp_path):
    """The sweeper's first write (its ledger) fails like a full disk would: one message naming the folder, no
    traceback, nothing launched."""
    (tmp_path / "a_file").write_text("")
    done = launch("-m", "seed=0", "algo=td3", "beta=0", *SMOKE, f"run_root={tmp_path / 'a_file' / 'runs'}",
                  "progress=false", cwd=tmp_path)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert f"Not a directory: '{tmp_path / 'a_file' / 'runs' / 'default'}'" in done.stderr
    assert "nothing was launched and no run was changed. Free space" in done.stderr
