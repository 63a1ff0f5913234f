"""Learning curves of a sweep: mean and bootstrap band against an exact computation, unequal lengths."""

import itertools

import numpy as np
import pandas as pd
import pytest
from synthetic_runs import write_run

from analysis import curves
from analysis.columns import column_label
from analysis.curves import build_curves, curves_figure, seed_band
from analysis.runs import load_runs

FINALS = (-20.0, -12.0, -15.0, -9.0, -30.0)


def exact_bootstrap_means(values):
    """Every resample of the runs (n^n index tuples, equally likely): the mean curve of each, [n^n, steps]."""
    n = len(values)
    return np.array([values[list(idx)].mean(axis=0) for idx in itertools.product(range(n), repeat=n)])


def test_band_is_the_percentile_interval_of_the_bootstrap_of_the_runs():
    values = np.array([[0.0, 1.0], [2.0, 5.0], [3.0, 3.0], [10.0, -4.0], [4.0, 0.5]])
    mean, low, high = seed_band(values, reps=4000, seed=1)
    np.testing.assert_allclose(mean, values.mean(axis=0))
    exact = exact_bootstrap_means(values)
    # A Monte Carlo percentile lies between the exact distribution's 1.5% and 3.5% (97% and 98.5%) points.
    assert np.all(np.percentile(exact, 1.5, axis=0) <= low) and np.all(low <= np.percentile(exact, 3.5, axis=0))
    assert np.all(np.percentile(exact, 96.5, axis=0) <= high) and np.all(high <= np.percentile(exact, 98.5, axis=0))


def test_curves_of_a_sweep_match_the_eval_files_and_leave_out_a_run_cut_short(tmp_path):
    """A completed run whose eval.csv lost its last two evaluations is damaged: left out and named,
    never plotted as a shorter curve."""
    for seed, final in enumerate(FINALS):
        write_run(tmp_path, "darc", "nav2d_v1", 0.001, seed, final=final, identity={"algo.nu": 0.1})
        write_run(tmp_path, "darc", "nav2d_v1", 0.001, seed, final=final + 5, identity={"algo.nu": 0.2})
    short = next(p for p in tmp_path.rglob("eval.csv") if "algo.nu=0.2" in str(p) and "seed3" in str(p))
    pd.read_csv(short).iloc[:-2].to_csv(short, index=False)
    runset = load_runs([tmp_path])
    (skipped,) = runset.skipped
    assert skipped.startswith(f"{short.parent}: DamagedRun") and "holds 8 whole rows" in skipped
    curves, grouping, notes = build_curves(runset.runs, "return_mean", ["algo.nu"], reps=300)
    assert [c.label for c in curves] == ["algo.nu=0.1", "algo.nu=0.2"] and {c.panel for c in curves} == {"2DNav-v1"}
    assert grouping.added == () and notes == []
    for curve, nu in zip(curves, ("0.1", "0.2"), strict=True):
        paths = [p for p in sorted(tmp_path.rglob("eval.csv")) if f"algo.nu={nu}/" in str(p) and p != short]
        evals = [pd.read_csv(p) for p in paths]
        matrix = np.stack([e["return_mean"].to_numpy() for e in evals])
        np.testing.assert_array_equal(curve.steps, evals[0]["step"])
        np.testing.assert_allclose(curve.mean, matrix.mean(axis=0))
        assert curve.n_runs == len(evals) and np.all(curve.low <= curve.mean) and np.all(curve.mean <= curve.high)
    fig = curves_figure(curves, "return_mean", reps=300)
    (ax,) = fig.get_axes()
    for line, band, curve in zip(ax.get_lines(), ax.collections, curves, strict=True):
        np.testing.assert_allclose(line.get_ydata(), curve.mean)
        ys = band.get_paths()[0].vertices[:, 1]
        assert ys.min() == pytest.approx(curve.low.min()) and ys.max() == pytest.approx(curve.high.max())
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["algo.nu=0.1 (n=5)", "algo.nu=0.2 (n=4)"]
    assert ax.get_xlabel() == "environment steps"


def test_a_cell_of_one_run_has_no_band_and_the_text_says_so(tmp_path):
    write_run(tmp_path, "darc", "nav2d_v1", 0.0, 0, final=-20.0)
    write_run(tmp_path, "darc", "nav2d_v1", 0.001, 0, final=-10.0)
    curves, _, _ = build_curves(load_runs([tmp_path]).runs, "return_mean", ["beta"], reps=50)
    fig = curves_figure(curves, "return_mean", reps=50)
    (ax,) = fig.get_axes()
    assert not ax.collections and len(ax.get_lines()) == 2  # lines, no bands
    assert " ".join(fig._suptitle.get_text().split()) == (
        "mean evaluation return over training: one run per cell, so no bootstrap band")
    assert ax.get_ylabel() == "mean evaluation return"
    write_run(tmp_path, "darc", "nav2d_v1", 0.001, 1, final=-12.0)  # now one cell has two runs
    curves, _, _ = build_curves(load_runs([tmp_path]).runs, "phi_cosine", ["beta"], reps=50)
    fig = curves_figure(curves, "phi_cosine", reps=50)
    assert len(fig.get_axes()[0].collections) == 1
    assert " ".join(fig._suptitle.get_text().split()).endswith("; none for the cells of one run (n=1)")
    assert " ".join(fig.get_axes()[0].get_ylabel().split()) == "mean pairwise cosine of actor representations"
    assert column_label("return_2") == "evaluation return of episode 3" and column_label("new_col") == "new_col"


def test_a_return_axis_goes_logarithmic_only_when_the_lines_span_two_decades_past_the_closest_end():
    def line(*means):
        return curves.Curve("p", "x", 1, np.arange(len(means)), np.array(means), np.array(means), np.array(means))

    assert curves.spans_decades([line(-40000.0, -300.0), line(-500.0, -98.0)])  # 40000 > 100 x 98
    assert not curves.spans_decades([line(-9000.0, -300.0), line(-500.0, -98.0)])  # 9000 < 9800
    assert curves.linear_threshold([line(-40000.0, -300.0), line(-500.0, -98.0)]) == 10.0
    assert curves.linear_threshold([line(-1250.0, -0.28)]) == 0.1
    fig = curves.curves_figure([line(-40000.0, -98.0)], "return_mean", symlog=True)
    assert fig.axes[0].get_yscale() == "symlog"
    assert curves.curves_figure([line(-40000.0, -98.0)], "return_mean").axes[0].get_yscale() == "linear"
