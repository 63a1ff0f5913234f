"""Loading run directories: discovery, final return, status, unreadable files, duplicates."""

import json
import os

import pytest
from synthetic_runs import BUDGET, curve, write_run

from analysis.runs import NoRunsError, load_runs, recompute_final_return


def test_finds_nested_runs_and_reads_their_identity(tmp_path):
    write_run(tmp_path / "sweep", "darc", "nav2d_v1", 0.001, 0, final=-10.0)
    write_run(tmp_path / "sweep" / "deeper" / "still", "td3", "hopper", 0.0, 3, final=100.0)
    runset = load_runs([tmp_path])
    assert [(r.algo, r.env, r.beta, r.n_actors, r.seed) for r in runset.runs] == [
        ("darc", "nav2d_v1", 0.001, 2, 0),
        ("td3", "hopper", 0.0, 1, 3),
    ]
    frame = runset.frame()
    assert list(frame["final_return"]) == [-10.0, 100.0]
    assert set(frame["status"]) == {"completed"}
    assert runset.runs[0].budget == BUDGET


def test_final_return_in_result_json_agrees_with_eval_csv(tmp_path):
    path = write_run(tmp_path, "cal", "ant_nav", 0.001, 0, final=-21.5)
    run = load_runs([tmp_path]).runs[0]
    recomputed = recompute_final_return(run.evals, run.total_steps, run.budget["final_window"])
    with open(path / "result.json") as f:
        stored = json.load(f)["final_return"]
    assert recomputed == pytest.approx(stored) == pytest.approx(-21.5)
    # By hand: the evaluations at steps 800, 900, 1000 (step > 1000 - 300).
    assert recomputed == pytest.approx(curve(-21.5)[-3:].mean())


def test_null_final_return_is_recomputed_and_a_disagreeing_one_is_flagged(tmp_path):
    null = write_run(tmp_path, "cal", "ant_nav", 0.0, 0, final=-30.0)
    result = json.loads((null / "result.json").read_text())
    result["final_return"] = None
    (null / "result.json").write_text(json.dumps(result))
    write_run(tmp_path, "cal", "ant_nav", 0.0, 1, final=-30.0, stored_final=-29.0)
    runset = load_runs([tmp_path])
    assert [r.final_return for r in runset.runs] == [pytest.approx(-30.0), -29.0]
    assert len(runset.warnings) == 1 and "seed1" in runset.warnings[0] and "-29" in runset.warnings[0]


def test_corrupt_csv_and_bad_result_json_are_skipped_and_counted(tmp_path):
    write_run(tmp_path, "darc", "nav2d_v1", 0.0, 0, final=-12.0)
    corrupt = write_run(tmp_path, "darc", "nav2d_v1", 0.0, 1, final=-12.0)
    (corrupt / "eval.csv").write_text("step,return_mean\n100,-3.0\nnot-a-number,oops\n")
    broken = write_run(tmp_path, "darc", "nav2d_v1", 0.0, 2, final=-12.0)
    (broken / "result.json").write_text('{"status": "completed", "algo": ')
    no_evals = write_run(tmp_path, "darc", "nav2d_v1", 0.0, 3, final=-12.0)
    (no_evals / "eval.csv").unlink()
    write_run(tmp_path, "darc", "nav2d_v1", 0.0, 4, final=-12.0, stored_final=float("nan"))
    runset = load_runs([tmp_path])
    assert [r.seed for r in runset.runs] == [0]
    assert len(runset.skipped) == 4
    assert all(any(f"seed{s}" in line for line in runset.skipped) for s in (1, 2, 3, 4))
    assert "without a finite final return" in runset.skipped[-1]


def test_stale_running_run_is_interrupted(tmp_path):
    path = write_run(tmp_path, "darc", "nav2d_v1", 0.0, 0, final=-12.0, status="running")
    write_run(tmp_path, "darc", "nav2d_v1", 0.0, 1, final=None, status="failed", error="ValueError: boom")
    now = os.path.getmtime(path / "result.json")
    assert [r.status for r in load_runs([tmp_path], stale_after_s=60, now=now + 10).runs] == [
        "running",
        "failed",
    ]
    later = load_runs([tmp_path], stale_after_s=60, now=now + 120).runs
    assert [r.status for r in later] == ["interrupted", "failed"]
    assert later[0].final_return is None and later[1].error == "ValueError: boom"


def test_duplicate_seed_prefers_the_completed_run(tmp_path):
    write_run(tmp_path / "a", "cal", "nav2d_v1", 0.0, 0, final=None, status="failed", error="x")
    write_run(tmp_path / "b", "cal", "nav2d_v1", 0.0, 0, final=-8.0)
    runset = load_runs([tmp_path / "a", tmp_path / "b"])
    assert [(r.status, r.final_return) for r in runset.runs] == [("completed", -8.0)]
    assert "duplicate seed 0" in runset.warnings[0]


def test_no_runs_says_where_it_looked(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(NoRunsError, match=r"empty.*missing \(does not exist\)"):
        load_runs([tmp_path / "empty", tmp_path / "missing"])
