"""Cells keyed on the whole identity: grouping by any key, keys added so nothing is pooled, bad keys."""

import pytest
from synthetic_runs import write_run

from analysis.cells import MixedCellError, UnknownKeyError, flat_identity, group_runs, varying_keys
from analysis.cli import main
from analysis.grids import TABLES
from analysis.runs import load_runs
from analysis.summary import summary_frame
from analysis.tables import build_table


def _nu_sweep(root, finals=None):
    """DARC on 2DNav-v1 at beta 0.001, nu 0.05 and 0.1, seeds 0-2; final return = -1000 * nu + seed."""
    for nu in (0.05, 0.1):
        for seed in range(3):
            write_run(root, "darc", "nav2d_v1", 0.001, seed, final=-1000 * nu + seed, identity={"algo.nu": nu})


def test_flatten_makes_dotted_hashable_keys():
    flat = flat_identity({"algo": {"name": "darc", "hidden": [32, 32]}, "env": {"kwargs": {}}, "beta": 0.0})
    assert flat == {"algo.name": "darc", "algo.hidden": (32, 32), "env.kwargs": "{}", "beta": 0.0}


def test_runs_differing_in_nu_are_two_cells_and_summary_keeps_them_apart(tmp_path):
    _nu_sweep(tmp_path)
    runset = load_runs([tmp_path])
    assert len(runset.runs) == 6 and runset.warnings == []  # no "duplicate seed": nothing merged
    assert varying_keys(runset.runs) == ["algo.nu"]
    frame, grouping = summary_frame(runset, ["algo", "beta"])
    assert grouping.added == ("algo.nu",) and "also grouped by algo.nu" in grouping.note()
    assert frame.to_dict("list") == {
        "algo": ["darc", "darc"], "beta": [0.001, 0.001], "algo.nu": [0.05, 0.1], "runs": [3, 3],
        "mean": [-49.0, -99.0], "std": [1.0, 1.0], "min": [-50.0, -100.0], "max": [-48.0, -98.0],
    }
    by_seed, _ = summary_frame(runset, ["algo.nu", "seed"])
    assert len(by_seed) == 6 and set(by_seed["runs"]) == {1}


def test_keys_that_follow_the_requested_ones_are_not_added(tmp_path):
    # env.id differs between the tasks but is fixed by env.name: grouping by env needs no env.id column.
    write_run(tmp_path, "darc", "nav2d_v1", 0.0, 0, final=-1.0)
    write_run(tmp_path, "darc", "nav2d_v2", 0.0, 0, final=-2.0)
    runs = load_runs([tmp_path]).runs
    assert varying_keys(runs) == ["env.name", "env.id"]
    assert group_runs(runs, ["env"]).keys == ("env",)
    assert group_runs(runs, ["algo"]).keys == ("algo", "env")  # a .name key is preferred to env.id, and shown short


def test_an_added_key_has_the_name_it_has_in_by(tmp_path, capsys):
    """summary --by beta over two algorithms adds the algorithm as `algo`, as --by algo names it."""
    for algo in ("darc", "cal"):
        write_run(tmp_path, algo, "nav2d_v1", 0.0, 0, final=-1.0)
    runset = load_runs([tmp_path])
    assert summary_frame(runset, ["beta"])[0].columns[:2].tolist() == ["beta", "algo"]
    assert summary_frame(runset, ["algo"])[0].columns[:1].tolist() == ["algo"]


def test_a_table_cell_holding_two_configurations_is_refused(tmp_path):
    _nu_sweep(tmp_path)
    with pytest.raises(MixedCellError, match=r"(?s)darc on nav2d_v1, beta 0.001, n_actors 2 holds runs of different"
                       r".*algo.nu: 0.05 \(3 runs, e.g. .*\); 0.1 \(3 runs"):
        build_table(TABLES[3], load_runs([tmp_path]))
    write_run(tmp_path / "one", "darc", "nav2d_v1", 0.001, 0, final=-5.0, identity={"algo.nu": 0.05})
    table = build_table(TABLES[3], load_runs([tmp_path / "one"]))  # one configuration: resolves as before
    assert table.cells[("0.001 (DARC)", "nav2d_v1")].values == (-5.0,)


def test_the_same_run_in_two_sweeps_is_one_run(tmp_path):
    write_run(tmp_path / "a", "cal", "nav2d_v1", 0.0, 0, final=-8.0)
    write_run(tmp_path / "b", "cal", "nav2d_v1", 0.0, 0, final=-8.0)  # identity differs in sweep only
    runset = load_runs([tmp_path])
    assert len(runset.runs) == 1
    assert runset.warnings[0].startswith("duplicate seed 0 of cal on nav2d_v1, beta 0, n_actors 2: using ")


def test_bad_keys_columns_and_empty_sweeps_are_clear_errors(tmp_path, capsys):
    _nu_sweep(tmp_path)
    with pytest.raises(UnknownKeyError, match=r"'algo.mu' \(did you mean algo.nu"):
        group_runs(load_runs([tmp_path]).runs, ["algo.mu"])
    assert main(["summary", str(tmp_path), "--by", "algo.mu"]) == 1
    assert "differ: algo.nu" in capsys.readouterr().err
    assert main(["curves", str(tmp_path), "--by", "nu", "--out", str(tmp_path / "o")]) == 1
    assert "cannot group by 'nu'" in capsys.readouterr().err
    assert main(["curves", str(tmp_path), "--column", "q_value", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "no eval.csv of the 6 completed runs has a column 'q_value'" in err and "phi_cosine" in err
    (tmp_path / "empty").mkdir()
    assert main(["curves", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 1
    assert "no run directories" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
