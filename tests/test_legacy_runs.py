"""Run directories written by the code of 19c62a4 (tests/data/legacy_runs) are still found, recognised as the
same experiments, and computed again bit for bit: a change of how identities, run paths or the run's lifecycle
are organised must not lose any of them. Since run paths name the budget (runs/<sweep>/<budget>/...),
a sweep finds each finished one at its old path and launches none of them; a launch of one moves it from its old
path to the new one (rdr/storage/migrate.py), which `moved` spells; nothing else about them may change."""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LEGACY = ROOT / "tests" / "data" / "legacy_runs"
GRID = ("[{algo:darc},{algo:td3,beta:0},{algo:darc,algo.nu:0.2},{algo:serda,env:hopper},"
        "{algo:teen,n_actors:3,beta:0.01},{algo:ccep,beta:0},{algo:cmaes},{algo:sac,beta:0,env:nav2d_v2},"
        "{algo:cal,budget.total_steps:200,budget.final_window:100}]")
COMMAND = ["-m", "device=cpu", "budget=smoke", "algo.hidden=[8]", "algo.batch_size=8", "threads=1",
           "trajectory_starts=0", "progress=false", "sweep=legacy", f"hydra.sweeper.grids={GRID}"]


def moved(relative: Path) -> Path:
    """The run path of today's code for a path of the old layout below the run root: the budget (smoke) follows
    the sweep (legacy)."""
    sweep, *rest = relative.parts
    return Path(sweep, "smoke", *rest)


def sweep(run_root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(ROOT / "launch.py"), *COMMAND, f"run_root={run_root}"], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def results(run_root: Path) -> dict[Path, dict]:
    return {p.parent.relative_to(run_root): json.loads(p.read_text()) for p in run_root.rglob("result.json")}


def eval_returns(run_dir: Path) -> list[tuple[str, str]]:
    """(step, return_mean) of every evaluation, as written (other columns may be added later)."""
    with open(run_dir / "eval.csv", newline="") as f:
        return [(row["step"], row["return_mean"]) for row in csv.DictReader(f)]


def files(root: Path) -> dict[Path, bytes]:
    """Every file of the run directories below root but what a launch always touches (Hydra's job log, the run's
    lock file); the sweep's own files (its progress ledger, multirun.yaml) lie above them."""
    runs = [p.parent for p in root.rglob("result.json")]
    return {p.relative_to(root): p.read_bytes() for run in runs for p in run.rglob("*")
            if p.is_file() and p.name not in ("launch.log", ".lock")}


def test_runs_of_the_old_code_are_found_skipped_and_moved_by_their_launch(tmp_path):
    shutil.copytree(LEGACY, tmp_path, dirs_exist_ok=True)
    before = files(tmp_path)
    done = sweep(tmp_path)
    assert "not launched: 9 jobs already finished (9 completed)" in done.stdout, done.stdout  # by the sweeper
    assert done.stdout.count("(the layout without the budget), which stays there") == 9, done.stdout
    assert files(tmp_path) == before  # nothing written, moved or removed
    # A launch of one of them (a single run here) moves it to today's path, then skips it
    single = [arg for arg in COMMAND if arg != "-m" and not arg.startswith("hydra.sweeper.grids")]
    darc = subprocess.run([sys.executable, str(ROOT / "launch.py"), *single, f"run_root={tmp_path}"], cwd=ROOT,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=600)
    assert darc.returncode == 0 and "moved " in darc.stdout and "skipped:" in darc.stdout, darc.stdout + darc.stderr
    old = Path("legacy", "darc", "nav2d_v1", "beta0.001-n2", "algo.batch_size=8,algo.hidden=[8]", "seed0")
    assert files(tmp_path) == {moved(p) if old in p.parents else p: c for p, c in before.items()}


def test_the_same_configs_give_the_old_codes_results_bit_for_bit(tmp_path):
    sweep(tmp_path)
    old, new = results(LEGACY), results(tmp_path)
    assert sorted(new) == sorted(map(moved, old))  # the same run paths, with the budget
    for path, stored in old.items():
        now = new[moved(path)]
        assert now["status"] == "completed"
        assert now["final_return"] == stored["final_return"], path
        assert now["identity"] == stored["identity"], path
        assert eval_returns(tmp_path / moved(path)) == eval_returns(LEGACY / path), path
