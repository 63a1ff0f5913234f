"""The beta search (python -m rdr.tune) and its report (python -m analysis tune)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
from helpers import ROOT
from optuna.trial import TrialState

from analysis import cli as analysis_cli
from analysis.runs import load_runs
from analysis.tune_report import history_figure
from rdr.run.outcomes import StopRun
from rdr.tune import study as studies
from rdr.tune.__main__ import main as tune_main
from rdr.tune.score import REFERENCES, normalised_return
from rdr.tune.space import Param, SpecError, parse_param, parse_space, split_top_level

optuna.logging.set_verbosity(optuna.logging.WARNING)


# ----- the search-space specs -----------------------------------------------------------------------------
def test_specs_parse_into_their_distributions():
    assert parse_param("beta=log:1e-4:1e-1") == Param("beta", "log", 1e-4, 1e-1)
    assert parse_param("algo.nu=float:0.05:0.2") == Param("algo.nu", "float", 0.05, 0.2)
    assert parse_param("algo.policy_freq=int:1:3") == Param("algo.policy_freq", "int", 1, 3)
    assert parse_param("algo.hidden=cat:[64,64],[256,256]").choices == ("[64,64]", "[256,256]")
    assert split_top_level("[1,[2,3]],{a: 1, b: 2},x") == ["[1,[2,3]]", "{a: 1, b: 2}", "x"]
    assert [p.key for p in parse_space(["algo.nu=float:0.05:0.2"], "1e-3:1e-1")] == ["beta", "algo.nu"]


@pytest.mark.parametrize("spec, says", [
    ("algo.nu", "KEY=KIND:ARGS"),
    ("algo.nu=gauss:0:1", "unknown kind 'gauss'"),
    ("algo.nu=float:0.2:0.05", "LOW must be below HIGH"),
    ("beta=log:0:0.1", "LOW > 0"),
    ("algo.policy_freq=int:1.5:3", "'1.5' is not an integer"),
    ("algo.nu=float:0.1", "exactly LOW:HIGH"),
    ("algo.nu=float:0:inf", "finite"),
    ("algo.hidden=cat:[64,64]", "two or more distinct"),
    ("seed=int:0:3", "cannot be searched"),
    ("budget=cat:smoke,demo", "cannot be searched"),
    ("retry=cat:diverged,restart", "cannot be searched"),  # runtime-only: both values would share a directory
])
def test_bad_specs_name_the_spec_and_what_is_allowed(spec, says):
    with pytest.raises(SpecError) as err:
        parse_param(spec)
    assert says in str(err.value) and spec in str(err.value)


@pytest.mark.parametrize("argv, says", [
    (["--param", "algo.nuu=float:0.05:0.2"], "algo.nuu"),  # no such key: Hydra refuses the override
    (["--param", "algo.batch_size=int:0:8"], "algo.batch_size=0"),  # an edge the schema's validation refuses
    (["--beta", "1e-3:1e-1", "algo=td3"], "n_actors >= 2"),  # RDR on a one-actor method
    (["--beta", "1e-3:1e-1", "--envs", "nav2d_v1,nav2d_v2"], "no normalisation range for nav2d_v2"),
    (["--beta", "1e-3:1e-1", "seed=0,1"], "one value"),
    (["--beta", "1e-3:1e-1", "beta=0.01"], "beta is searched"),
    (["--beta", "1e-3:1e-1", "sweep=mine"], "set by the tuner"),
    ([], "nothing to search"),
])
def test_bad_requests_are_refused_before_anything_is_created(tmp_path, capsys, argv, says):
    root = tmp_path / "runs"
    assert tune_main(["--study", "s", *argv, f"run_root={root}"]) == 2
    assert says in capsys.readouterr().err
    assert not root.exists()


def test_a_storage_that_cannot_be_opened_is_refused_and_left_alone(tmp_path, capsys):
    db = tmp_path / "runs" / "s" / "study.db"
    db.parent.mkdir(parents=True)
    db.write_text("not a database")
    assert tune_main(["--study", "s", "--beta", "1e-3:1e-1", f"run_root={tmp_path / 'runs'}"]) == 2
    assert f"cannot open the study's storage {db}" in capsys.readouterr().err
    assert db.read_text() == "not a database" and sorted(db.parent.iterdir()) == [db]


# ----- the objective's pieces -----------------------------------------------------------------------------
def test_normalised_return_maps_random_to_0_and_optimum_to_1():
    low, high = REFERENCES["nav2d_v1"]
    assert (low, high) == (-1246.2, -0.2833)
    assert normalised_return(low, (low, high)) == 0.0
    assert normalised_return(high, (low, high)) == 1.0
    assert normalised_return(-623.24165, (low, high)) == pytest.approx(0.5)


def test_a_trials_runs_are_the_directories_launch_py_would_use():
    plan = studies.Plan("st", (parse_param("algo.nu=float:0.05:0.2"),), ("algo=darc", "run_root=/r"),
                        envs=("nav2d_v1",), seeds=(3, 4), references=None)
    runs = [studies.compose_run(o) for o in plan.run_overrides({"beta": "0.01", "algo.nu": "0.1"})]
    assert [str(d) for _, d in runs] == [f"/r/st/demo/darc/nav2d_v1/beta0.01-n2/algo.nu=0.1/seed{s}" for s in (3, 4)]
    assert [cfg.algo.nu for cfg, _ in runs] == [0.1, 0.1] and [cfg.sweep for cfg, _ in runs] == ["st", "st"]


class FakeTrial:
    def __init__(self, prune: bool) -> None:
        self.prune, self.reports = prune, []

    def report(self, value: float, step: int) -> None:
        self.reports.append((step, value))

    def should_prune(self) -> bool:
        return self.prune


def test_the_sink_reports_each_evaluation_at_the_trials_step_and_stops_a_pruned_run():
    trial = FakeTrial(prune=False)
    sink = studies.PruningSink(trial, offset=1000, total_steps=300, score=lambda r: r / 10)
    sink("train", {"step": 100, "critic_loss": 1.0})
    sink("eval", {"step": 100, "return_mean": -50.0})
    assert trial.reports == [(1100, -5.0)]
    trial.prune = True
    sink("eval", {"step": 300, "return_mean": -40.0})  # the run's last evaluation: reported, the run completes
    assert trial.reports[-1] == (1300, -4.0)
    with pytest.raises(StopRun) as stop:
        sink("eval", {"step": 200, "return_mean": -60.0})
    assert stop.value.status == "pruned"


def test_killed_trials_that_were_retried_do_not_count():
    study = optuna.create_study(direction="maximize")
    study.optimize(lambda t: t.suggest_float("beta", 1e-3, 1e-1, log=True), n_trials=2)
    killed = study.ask({"beta": optuna.distributions.FloatDistribution(1e-3, 1e-1, log=True)})
    study.tell(killed, state=TrialState.FAIL)
    assert studies.counted_trials(study) == 3  # a failure nobody retried counts (a diverged run, say)
    studies.retry()(study, study.trials[killed.number])
    assert studies.counted_trials(study) == 2
    assert study.trials[-1].state == TrialState.WAITING and study.trials[-1].params == study.trials[2].params
    assert studies.shares(5, 2) == [3, 2] and studies.shares(1, 3) == [1]


# ----- a real study: pruned, killed, resumed, reported --------------------------------------------------
STUDY = ["--study", "nav", "--trials", "4", "--beta", "1e-4:1e-1", "--raw", "--prune-after", "1", "--heartbeat", "1",
         "env=nav2d_v1", "budget=smoke", "env.max_episode_steps=50", "algo.hidden=[8]", "algo.batch_size=8",
         "threads=1", "progress=false"]


def _results(root: Path) -> dict[Path, dict]:
    return {p.parent: json.loads(p.read_text()) for p in root.rglob("result.json")}


def _kill_mid_run(cmd: list[str], root: Path, log: Path, timeout: float = 300) -> None:
    """Start the study and SIGKILL it once a run has a checkpoint but has not finished."""
    with open(log, "w") as stderr:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr)
        deadline = time.monotonic() + timeout
        try:
            while time.monotonic() < deadline and proc.poll() is None:
                running = [d for d, r in _results(root).items() if r["status"] == "running"]
                if any((d / "checkpoint.pt").exists() for d in running):
                    os.kill(proc.pid, signal.SIGKILL)
                    proc.wait()
                    return
                time.sleep(0.01)
        finally:
            if proc.poll() is None:
                proc.kill()
    pytest.fail(f"the study ended or stalled before a run had a checkpoint: {log.read_text()[-2000:]}")


def test_a_study_prunes_resumes_after_a_kill_and_is_reported(tmp_path, capsys):
    root = tmp_path / "runs"
    argv = [*STUDY, f"run_root={root}"]
    _kill_mid_run([sys.executable, "-m", "rdr.tune", *argv], root, tmp_path / "killed.log")
    storage = optuna.storages.RDBStorage(studies.storage_url(root / "nav"))
    assert [t.state for t in optuna.load_study(study_name="nav", storage=storage).trials][-1] == TrialState.RUNNING
    killed_dir = next(d for d, r in _results(root).items() if r["status"] == "running")

    time.sleep(2.5)  # two heartbeats (--heartbeat 1) without one: the killed trial is stale
    assert tune_main(argv) == 0
    resumed = capsys.readouterr().out
    assert f"resuming {killed_dir} from step" in resumed

    study = optuna.load_study(study_name="nav", storage=storage)
    counted = [t for t in study.trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    failed = [t for t in study.trials if t.state == TrialState.FAIL]
    assert len(counted) == 4 and len(failed) == 1 and studies.counted_trials(study) == 4
    retry = next(t for t in counted if studies.RetryHeartbeatStaleTrialCallback.retried_trial_number(t) is not None)
    assert retry.params == failed[0].params and retry.user_attrs[studies.RUNS_ATTR] == [str(killed_dir)]

    # every counted trial is one run directory of its own, recorded with the trial's outcome
    results = _results(root)
    assert sorted(str(d) for d in results) == sorted(t.user_attrs[studies.RUNS_ATTR][0] for t in counted)
    for t in counted:
        result = results[Path(t.user_attrs[studies.RUNS_ATTR][0])]
        assert result["beta"] == t.params["beta"]
        assert result["status"] == {TrialState.COMPLETE: "completed", TrialState.PRUNED: "pruned"}[t.state]
    pruned = [t for t in counted if t.state == TrialState.PRUNED]
    assert pruned, "the seeded study prunes at least one trial"
    for t in pruned:
        run_dir = Path(t.user_attrs[studies.RUNS_ATTR][0])
        step = max(t.intermediate_values)
        assert results[run_dir]["steps"] == step < 300 and not (run_dir / "checkpoint.pt").exists()
        assert (run_dir / "eval.csv").read_text().count("\n") == 1 + step // 100
        # the median rule, computed here: its best report so far is below the median of the earlier finished
        # trials' reports at that step
        earlier = [u.intermediate_values[step] for u in counted if u.state == TrialState.COMPLETE
                   and u.datetime_complete < t.datetime_complete and step in u.intermediate_values]
        assert max(t.intermediate_values.values()) < np.median(earlier)
    completed = [t for t in counted if t.state == TrialState.COMPLETE]
    runset = load_runs([root])  # the analysis reads every trial, pruned ones with their own status
    assert not runset.skipped and sorted(r.status for r in runset.runs) == sorted(
        results[Path(t.user_attrs[studies.RUNS_ATTR][0])]["status"] for t in counted)
    assert study.best_value == max(results[Path(t.user_attrs[studies.RUNS_ATTR][0])]["final_return"]
                                   for t in completed)

    # the same study with another search space is refused, nothing run
    assert tune_main([*argv, "--param", "algo.nu=float:0.05:0.2"]) == 2
    assert "started with another plan" in capsys.readouterr().err
    assert len(optuna.load_study(study_name="nav", storage=storage).trials) == 5

    out = tmp_path / "figs"
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*")}
    assert analysis_cli.main(["tune", str(root), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"| {study.best_trial.number} | {study.best_value:.4f} |" in printed
    assert "5 trials (0 running, " in printed and "parameter importances" in printed
    assert (out / "tune_nav.png").stat().st_size > 0 and (out / "tune_nav.pdf").stat().st_size > 0
    history = history_figure(study).axes[0]  # the completed trials' scores, then the pruned ones' last reports
    assert history.collections[0].get_offsets().tolist() == [[t.number, t.value] for t in completed]
    assert history.collections[1].get_offsets().tolist() == [
        [t.number, t.intermediate_values[max(t.intermediate_values)]] for t in pruned]
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*")} == before  # read only


def test_analysis_tune_refuses_a_missing_or_unreadable_storage(tmp_path, capsys):
    assert analysis_cli.main(["tune", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    assert "no study.db" in capsys.readouterr().err
    (tmp_path / "study.db").write_text("not a database")
    assert analysis_cli.main(["tune", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    assert "cannot read the Optuna storage" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_parallel_workers_share_the_study(tmp_path):
    """Two joblib workers, one torch thread per run, one storage: the study holds exactly --trials trials, each
    with its own run directory."""
    root = tmp_path / "runs"
    argv = [*(a for a in STUDY if a != "threads=1"), "--n-jobs", "2", "--pruner", "none", f"run_root={root}"]
    done = subprocess.run([sys.executable, "-m", "rdr.tune", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    study = optuna.load_study(study_name="nav", storage=studies.storage_url(root / "nav"))
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 4
    results = _results(root)
    assert len(results) == 4 and {r["torch_threads"] for r in results.values()} == {1}
    assert sorted(r["beta"] for r in results.values()) == sorted(t.params["beta"] for t in study.trials)


def test_the_report_figure_has_integer_trial_ticks_and_a_legend_on_every_panel():
    from optuna.distributions import FloatDistribution
    from optuna.trial import create_trial

    study = optuna.create_study(study_name="s", direction="maximize")
    beta = {"beta": FloatDistribution(1e-4, 1e-1, log=True)}
    for value, state in ((0.9, TrialState.COMPLETE), (0.95, TrialState.COMPLETE), (0.5, TrialState.PRUNED)):
        study.add_trial(create_trial(params={"beta": value / 10}, distributions=beta, state=state,
                                     value=value if state == TrialState.COMPLETE else None,
                                     intermediate_values={1000: value - 0.3, 2000: value}))
    fig = history_figure(study)
    fig.canvas.draw()
    history, steps, against = fig.axes
    assert all(float(t).is_integer() for t in history.get_xticks())
    assert [t.get_text() for t in steps.get_legend().get_texts()] == ["completed", "pruned"]
    assert [t.get_text() for t in against.get_legend().get_texts()] == ["completed", "pruned (last report)"]
    assert history.get_legend() is not None
